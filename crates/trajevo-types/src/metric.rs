use std::fmt;
use std::str::FromStr;

/// How minADE/minFDE pick among the K samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MetricMode {
    /// The reference protocol: the K samples are scene-level hypotheses; minADE and minFDE are each
    /// minimised over k on their own (the two k may differ).
    #[default]
    Joint,
    /// One k* minimising 0.6·ADE_k + 0.4·FDE_k; both reported at k*.
    Single,
    /// The deep-learning literature's best-of-K: the minimum over k for each agent separately,
    /// then averaged over agents.
    PerAgent,
}

impl MetricMode {
    pub const ALL: [MetricMode; 3] = [MetricMode::Joint, MetricMode::Single, MetricMode::PerAgent];

    pub fn name(self) -> &'static str {
        match self {
            MetricMode::Joint => "joint",
            MetricMode::Single => "single",
            MetricMode::PerAgent => "per-agent",
        }
    }
}

impl fmt::Display for MetricMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for MetricMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        MetricMode::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("unknown metric mode {s:?}; expected joint, single or per-agent"))
    }
}
