/// A heuristic shipped with trajevo-rs (`python/baselines/`), compiled in.
#[derive(Debug, Clone, Copy)]
pub struct Baseline {
    pub name: &'static str,
    pub file: &'static str,
    pub source: &'static str,
}

/// The literals of a shipped baseline that are the benchmark's lengths (`{p}`: the predicted frames,
/// `{p1}`: one more, `{o}`: the observed ones, `{op}`: both), as (the text on the benchmark, the
/// text for any shape). Each must be in its file (a test checks it), so that a baseline edited without
/// this list fails loudly instead of silently keeping 12 steps.
const HORIZON: [(&str, &str, &str); 7] = [
    ("cvm.py", "np.arange(1, 13,", "np.arange(1, {p1},"),
    ("cvm_s.py", "np.arange(1, 13,", "np.arange(1, {p1},"),
    ("constant_acc.py", "np.arange(1, 13,", "np.arange(1, {p1},"),
    ("ctrv.py", "np.arange(1, 13,", "np.arange(1, {p1},"),
    ("cscrctr.py", "np.arange(1, 13,", "np.arange(1, {p1},"),
    ("social_force.py", "np.empty((12, k, n, 2))", "np.empty(({p}, k, n, 2))"),
    ("social_force.py", "for step in range(12):", "for step in range({p}):"),
];

/// LinReg's: its fit is over the observed frames too.
const LINREG: [(&str, &str); 4] = [
    ("np.arange(8, dtype", "np.arange({o}, dtype"),
    ("reshape(8, n * 2)", "reshape({o}, n * 2)"),
    ("np.arange(8, 20,", "np.arange({o}, {op},"),
    (".reshape(12, n, 2)", ".reshape({p}, n, 2)"),
];

impl Baseline {
    /// The source for scenes of `shape`: the shipped text itself on the benchmark's 8 + 12 (its hash is
    /// what run folders, recorded runs and the cache know), else with its length literals replaced by
    /// the shape's (a custom dataset's seed, init examples, reference and report rows).
    pub fn source_for(&self, shape: trajevo_types::Shape) -> std::borrow::Cow<'static, str> {
        if shape == trajevo_types::Shape::ETH_UCY {
            return std::borrow::Cow::Borrowed(self.source);
        }
        let fill = |t: &str| {
            t.replace("{p1}", &(shape.fut_len + 1).to_string())
                .replace("{op}", &shape.seq_len().to_string())
                .replace("{p}", &shape.fut_len.to_string())
                .replace("{o}", &shape.obs_len.to_string())
        };
        let mut text = self.source.to_string();
        let pairs: Vec<(&str, &str)> = if self.file == "linreg.py" {
            LINREG.to_vec()
        } else {
            HORIZON.iter().filter(|(f, _, _)| *f == self.file).map(|&(_, a, b)| (a, b)).collect()
        };
        for (from, to) in pairs {
            text = text.replace(from, &fill(to));
        }
        std::borrow::Cow::Owned(text)
    }
}

macro_rules! baseline {
    ($name:literal, $file:literal) => {
        Baseline { name: $name, file: $file, source: include_str!(concat!("../../../python/baselines/", $file)) }
    };
}

/// Every baseline, in the order of the published tables.
pub const BASELINES: [Baseline; 7] = [
    baseline!("CVM", "cvm.py"),
    baseline!("CVM-S", "cvm_s.py"),
    baseline!("ConstantAcc", "constant_acc.py"),
    baseline!("CTRV", "ctrv.py"),
    baseline!("CSCRCTR", "cscrctr.py"),
    baseline!("LinReg", "linreg.py"),
    baseline!("SocialForce", "social_force.py"),
];

#[cfg(test)]
mod tests {
    use trajevo_types::Shape;

    use super::*;

    /// Every length literal is where the list says: a baseline edited without the list fails here.
    #[test]
    fn every_length_literal_is_in_its_baseline() {
        for b in BASELINES {
            let pairs: Vec<&str> = if b.file == "linreg.py" {
                LINREG.iter().map(|p| p.0).collect()
            } else {
                HORIZON.iter().filter(|h| h.0 == b.file).map(|h| h.1).collect()
            };
            assert!(!pairs.is_empty(), "{}: no length literal listed", b.file);
            for from in pairs {
                assert_eq!(b.source.matches(from).count(), 1, "{}: {from:?}", b.file);
            }
        }
    }

    #[test]
    fn the_benchmark_gets_the_shipped_text_and_other_lengths_their_own() {
        for b in BASELINES {
            assert_eq!(b.source_for(Shape::ETH_UCY), b.source, "{}", b.file);
            let own = b.source_for(Shape::new(5, 7));
            for gone in ["np.arange(1, 13,", "range(12)", "(12, k", "np.arange(8,", "reshape(8,", "reshape(12,"] {
                assert!(!own.contains(gone), "{}: {gone:?} left in:\n{own}", b.file);
            }
        }
        let linreg = BASELINES.iter().find(|b| b.name == "LinReg").unwrap().source_for(Shape::new(5, 7));
        assert!(linreg.contains("np.arange(5, 12,") && linreg.contains(".reshape(7, n, 2)"), "{linreg}");
    }
}
