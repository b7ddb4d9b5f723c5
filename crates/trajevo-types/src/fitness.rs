//! Fitness aggregations: one number per candidate from its figures per scene group (issue 17).
//!
//! A candidate scored on a fitness part has, per scene group (`trajevo_data::SceneSet::groups`), a
//! [`GroupFigures`]: scenes, minADE, minFDE and J over that group's windows. How those become the one
//! number the search minimises is a [`Fitness`]. The reference of the relative ones is CVM's J on the
//! same group. `docs/method.md` ("Fitness aggregations") says what each is for. The functions are pure
//! and cheap; the search, the journal and `trajevo-rs analyze` all call them.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// How a candidate's per-group figures become its fitness (lower is better).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Fitness {
    /// J over all windows: the mean of group J weighted by scenes (the published fitness).
    #[default]
    Pooled,
    /// The mean of group J: every group weighs the same.
    Macro,
    /// The mean over groups of J / J of CVM on the group.
    Relative,
    /// The largest over groups of J / J of CVM on the group.
    Worst,
    /// The mean of those ratios plus a one-standard-deviation allowance for a scene not seen
    /// ([`upper`]).
    Upper,
}

impl Fitness {
    /// Every aggregation, simplest first (the order ties are settled in, `README.md`).
    pub const ALL: [Fitness; 5] = [Fitness::Pooled, Fitness::Macro, Fitness::Relative, Fitness::Worst, Fitness::Upper];

    pub fn name(self) -> &'static str {
        match self {
            Fitness::Pooled => "pooled",
            Fitness::Macro => "macro",
            Fitness::Relative => "relative",
            Fitness::Worst => "worst",
            Fitness::Upper => "upper",
        }
    }

    /// Whether it divides by the reference's J (CVM's) on each group.
    pub fn needs_reference(self) -> bool {
        matches!(self, Fitness::Relative | Fitness::Worst | Fitness::Upper)
    }

    /// The fitness of `groups`; `reference` holds the reference's figures on the same groups (by name,
    /// with the same scene counts) and is read only when [`Fitness::needs_reference`].
    pub fn aggregate(self, groups: &[GroupFigures], reference: &[GroupFigures]) -> Result<f64, FitnessError> {
        match self {
            Fitness::Pooled => pooled(groups),
            Fitness::Macro => macro_mean(groups),
            Fitness::Relative => relative(&ratios(groups, reference)?),
            Fitness::Worst => worst(&ratios(groups, reference)?),
            Fitness::Upper => upper(&ratios(groups, reference)?),
        }
    }
}

impl fmt::Display for Fitness {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Fitness {
    type Err = FitnessError;
    fn from_str(s: &str) -> Result<Fitness, FitnessError> {
        Fitness::ALL
            .into_iter()
            .find(|f| f.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| FitnessError::Unknown(s.to_string()))
    }
}

/// A candidate's figures on one scene group of the fitness part.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupFigures {
    /// The group's name (`trajevo_data::scene_group`).
    pub group: String,
    pub scenes: usize,
    pub min_ade: f64,
    pub min_fde: f64,
    /// J = 0.6·minADE + 0.4·minFDE over the group's scenes.
    pub objective: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitnessError {
    #[error("unknown fitness aggregation {0:?}; expected one of pooled, macro, relative, worst, upper")]
    Unknown(String),
    #[error("no scene groups to aggregate (an empty fitness part?)")]
    NoGroups,
    #[error("group {group} has no figures of the reference (CVM): score the reference on the same groups")]
    MissingReference { group: String },
    #[error(
        "group {group}: the reference was scored on {reference} scenes, the candidate on {candidate}; score both on \
         the same fitness part"
    )]
    SceneMismatch { group: String, candidate: usize, reference: usize },
    #[error("group {group}: the reference's J is {objective}, not a positive number; a ratio to it means nothing")]
    BadReference { group: String, objective: f64 },
}

fn nonempty(groups: &[GroupFigures]) -> Result<&[GroupFigures], FitnessError> {
    if groups.is_empty() { Err(FitnessError::NoGroups) } else { Ok(groups) }
}

/// Σ scenes·J / Σ scenes: J over all windows (J is linear in the per-scene figures), today's fitness.
pub fn pooled(groups: &[GroupFigures]) -> Result<f64, FitnessError> {
    let groups = nonempty(groups)?;
    let scenes: usize = groups.iter().map(|g| g.scenes).sum();
    Ok(groups.iter().map(|g| g.scenes as f64 * g.objective).sum::<f64>() / scenes.max(1) as f64)
}

/// The plain mean of group J (`macro`: every group weighs the same, whatever its window count).
pub fn macro_mean(groups: &[GroupFigures]) -> Result<f64, FitnessError> {
    let groups = nonempty(groups)?;
    Ok(groups.iter().map(|g| g.objective).sum::<f64>() / groups.len() as f64)
}

/// J / J_ref per group, in `groups`' order: the reference matched by group name and checked to cover
/// the same scenes.
pub fn ratios(groups: &[GroupFigures], reference: &[GroupFigures]) -> Result<Vec<f64>, FitnessError> {
    nonempty(groups)?
        .iter()
        .map(|g| {
            let r = reference
                .iter()
                .find(|r| r.group == g.group)
                .ok_or_else(|| FitnessError::MissingReference { group: g.group.clone() })?;
            if r.scenes != g.scenes {
                return Err(FitnessError::SceneMismatch {
                    group: g.group.clone(),
                    candidate: g.scenes,
                    reference: r.scenes,
                });
            }
            if !(r.objective.is_finite() && r.objective > 0.0) {
                return Err(FitnessError::BadReference { group: g.group.clone(), objective: r.objective });
            }
            Ok(g.objective / r.objective)
        })
        .collect()
}

/// The mean of the ratios to the reference (`relative`).
pub fn relative(ratios: &[f64]) -> Result<f64, FitnessError> {
    if ratios.is_empty() {
        return Err(FitnessError::NoGroups);
    }
    Ok(ratios.iter().sum::<f64>() / ratios.len() as f64)
}

/// The largest ratio to the reference (`worst`).
pub fn worst(ratios: &[f64]) -> Result<f64, FitnessError> {
    if ratios.is_empty() {
        return Err(FitnessError::NoGroups);
    }
    Ok(ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max))
}

/// `upper`: r̄ + s·√(1 + 1/G) over the G ratios, s their sample standard deviation (0 for one group):
/// the mean plus one predictive standard deviation of the ratio on one more scene, were the training
/// groups and the held-out scene draws from one population of scenes (`docs/method.md`).
pub fn upper(ratios: &[f64]) -> Result<f64, FitnessError> {
    let mean = relative(ratios)?;
    let g = ratios.len() as f64;
    if ratios.len() < 2 {
        return Ok(mean);
    }
    let variance = ratios.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (g - 1.0);
    Ok(mean + variance.sqrt() * (1.0 + 1.0 / g).sqrt())
}

/// The index of the lowest finite value; ties go to the first (the earliest candidate). `None` when
/// none is finite.
pub fn pick(values: &[f64]) -> Option<usize> {
    let mut best: Option<usize> = None;
    for (i, v) in values.iter().enumerate() {
        if v.is_finite() && best.is_none_or(|b| *v < values[b]) {
            best = Some(i);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fig(group: &str, scenes: usize, min_ade: f64, min_fde: f64) -> GroupFigures {
        GroupFigures { group: group.into(), scenes, min_ade, min_fde, objective: 0.6 * min_ade + 0.4 * min_fde }
    }

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-12, "{a} != {b}");
    }

    /// A candidate and CVM on three groups. By hand:
    /// candidate J: a = 0.6·0.5 + 0.4·1.0 = 0.7 (100 scenes), b = 0.6·0.2 + 0.4·0.5 = 0.32 (300),
    /// c = 0.6·1.0 + 0.4·2.5 = 1.6 (50);
    /// CVM J: a = 0.6·0.5 + 0.4·1.25 = 0.8, b = 0.6·0.4 + 0.4·0.6 = 0.48, c = 0.6·1.0 + 0.4·1.5 = 1.2.
    fn case() -> (Vec<GroupFigures>, Vec<GroupFigures>) {
        (
            vec![fig("a", 100, 0.5, 1.0), fig("b", 300, 0.2, 0.5), fig("c", 50, 1.0, 2.5)],
            vec![fig("a", 100, 0.5, 1.25), fig("b", 300, 0.4, 0.6), fig("c", 50, 1.0, 1.5)],
        )
    }

    #[test]
    fn pooled_is_the_scene_weighted_mean_of_group_j() {
        let (groups, _) = case();
        // (100·0.7 + 300·0.32 + 50·1.6) / 450 = (70 + 96 + 80) / 450 = 246 / 450
        close(pooled(&groups).unwrap(), 246.0 / 450.0);
        // The same as J of the pooled means: minADE (50 + 60 + 50)/450, minFDE (100 + 150 + 125)/450.
        close(pooled(&groups).unwrap(), 0.6 * 160.0 / 450.0 + 0.4 * 375.0 / 450.0);
    }

    #[test]
    fn macro_weighs_every_group_the_same() {
        let (groups, _) = case();
        // (0.7 + 0.32 + 1.6) / 3 = 2.62 / 3
        close(macro_mean(&groups).unwrap(), 2.62 / 3.0);
    }

    #[test]
    fn relative_worst_and_upper_use_the_ratios_to_cvm() {
        let (groups, cvm) = case();
        // Ratios: 0.7/0.8 = 0.875, 0.32/0.48 = 2/3, 1.6/1.2 = 4/3.
        let r = ratios(&groups, &cvm).unwrap();
        close(r[0], 0.875);
        close(r[1], 2.0 / 3.0);
        close(r[2], 4.0 / 3.0);
        // Mean: (0.875 + 0.6667 + 1.3333) / 3 = 2.875 / 3 = 0.958333...
        close(Fitness::Relative.aggregate(&groups, &cvm).unwrap(), 2.875 / 3.0);
        close(Fitness::Worst.aggregate(&groups, &cvm).unwrap(), 4.0 / 3.0);
        // Deviations from 23/24: 0.875 − 23/24 = −1/12, 2/3 − 23/24 = −7/24, 4/3 − 23/24 = 9/24;
        // squares (4 + 49 + 81)/576 = 134/576, / (G − 1 = 2) = 67/576; × (1 + 1/3) = 67/432.
        close(Fitness::Upper.aggregate(&groups, &cvm).unwrap(), 23.0 / 24.0 + (67.0f64 / 432.0).sqrt());
    }

    /// The reference is matched by name, not position.
    #[test]
    fn the_reference_is_matched_by_group_name() {
        let (groups, mut cvm) = case();
        cvm.reverse();
        close(Fitness::Worst.aggregate(&groups, &cvm).unwrap(), 4.0 / 3.0);
        close(Fitness::Relative.aggregate(&groups, &cvm).unwrap(), 2.875 / 3.0);
    }

    /// The aggregations can disagree: `pooled` prefers the candidate strong on the big group, the
    /// others the one that is never much worse than CVM.
    #[test]
    fn the_aggregations_rank_a_specialist_and_a_generalist_differently() {
        let cvm = vec![fig("big", 900, 0.5, 1.0), fig("small", 100, 0.5, 1.0)]; // J 0.7 on both
        // Specialist: J 0.56 on big (0.8 of CVM), 1.05 on small (1.5). Generalist: 0.63 on both (0.9).
        let specialist = vec![fig("big", 900, 0.4, 0.8), fig("small", 100, 0.75, 1.5)];
        let generalist = vec![fig("big", 900, 0.45, 0.9), fig("small", 100, 0.45, 0.9)];
        let value = |f: Fitness, g: &[GroupFigures]| f.aggregate(g, &cvm).unwrap();
        // pooled: specialist (900·0.56 + 100·1.05)/1000 = 0.609 < 0.63.
        close(value(Fitness::Pooled, &specialist), 0.609);
        close(value(Fitness::Pooled, &generalist), 0.63);
        // macro: specialist (0.56 + 1.05)/2 = 0.805 > 0.63.
        close(value(Fitness::Macro, &specialist), 0.805);
        // relative: (0.8 + 1.5)/2 = 1.15 > 0.9; worst 1.5 > 0.9; upper 1.15 + 0.4950·1.2247 > 0.9.
        close(value(Fitness::Relative, &specialist), 1.15);
        close(value(Fitness::Worst, &specialist), 1.5);
        close(value(Fitness::Upper, &generalist), 0.9);
        for f in Fitness::ALL {
            let (s, g) = (value(f, &specialist), value(f, &generalist));
            assert_eq!(pick(&[s, g]), Some(if f == Fitness::Pooled { 0 } else { 1 }), "{f}");
        }
    }

    #[test]
    fn upper_of_one_group_is_its_ratio() {
        close(upper(&[1.25]).unwrap(), 1.25);
        // Equal ratios have no spread: upper is their mean.
        close(upper(&[0.9, 0.9, 0.9]).unwrap(), 0.9);
    }

    #[test]
    fn bad_inputs_are_errors_naming_the_group() {
        let (groups, cvm) = case();
        assert_eq!(pooled(&[]), Err(FitnessError::NoGroups));
        assert_eq!(Fitness::Worst.aggregate(&[], &cvm), Err(FitnessError::NoGroups));
        assert_eq!(
            Fitness::Relative.aggregate(&groups, &cvm[..2]),
            Err(FitnessError::MissingReference { group: "c".into() })
        );
        // Pooled and macro need no reference.
        assert!(Fitness::Macro.aggregate(&groups, &[]).is_ok());
        let mut other = cvm.clone();
        other[1].scenes = 299;
        let err = Fitness::Worst.aggregate(&groups, &other).unwrap_err();
        assert!(err.to_string().contains("group b") && err.to_string().contains("299"), "{err}");
        other[1].scenes = 300;
        other[1].objective = 0.0;
        assert!(matches!(Fitness::Upper.aggregate(&groups, &other), Err(FitnessError::BadReference { .. })));
    }

    #[test]
    fn pick_takes_the_lowest_finite_and_the_first_of_ties() {
        assert_eq!(pick(&[0.5, 0.4, 0.4, f64::NAN]), Some(1));
        assert_eq!(pick(&[f64::INFINITY, 0.9]), Some(1));
        assert_eq!(pick(&[f64::INFINITY]), None);
        assert_eq!(pick(&[]), None);
    }

    #[test]
    fn names_round_trip_in_serde_and_text() {
        for f in Fitness::ALL {
            assert_eq!(f.name().parse::<Fitness>().unwrap(), f);
            assert_eq!(serde_json::to_string(&f).unwrap(), format!("\"{}\"", f.name()));
            assert_eq!(serde_json::from_str::<Fitness>(&format!("\"{f}\"")).unwrap(), f);
        }
        assert_eq!(Fitness::default(), Fitness::Pooled);
        assert!("mean".parse::<Fitness>().unwrap_err().to_string().contains("pooled, macro"));
    }
}
