/// A heuristic shipped with trajevo-rs (`python/baselines/`), compiled in.
#[derive(Debug, Clone, Copy)]
pub struct Baseline {
    pub name: &'static str,
    pub file: &'static str,
    pub source: &'static str,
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
