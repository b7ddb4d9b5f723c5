use std::fmt;
use std::str::FromStr;

/// How minADE/minFDE pick among the K samples, and how scenes and agents are averaged
/// (`docs/protocol.md`, Metrics).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MetricMode {
    /// The reference protocol: the K samples are scene-level hypotheses; minADE and minFDE are each
    /// minimised over k on their own (the two k may differ). These are the joint metrics JADE/JFDE.
    #[default]
    Joint,
    /// One k* minimising 0.6·ADE_k + 0.4·FDE_k; both reported at k*.
    Single,
    /// The published TrajEvo code's objective: one k* per scene minimising the mean squared error
    /// over agents, steps and both coordinates; both figures reported at k*, J is that MSE.
    Mse,
    /// The deep-learning literature's best-of-K: the minimum over k for each agent separately,
    /// pooled over every agent of the split (each agent weighs the same).
    ///
    /// Before evaluator protocol 6 this name meant [`MetricMode::PerAgentScene`]; the protocol is in
    /// every cache key and run manifest, so a result of the old meaning is never taken for the new.
    PerAgent,
    /// The per-agent minimum averaged over the agents of each scene, then over scenes (each scene
    /// weighs the same).
    PerAgentScene,
}

impl MetricMode {
    pub const ALL: [MetricMode; 5] =
        [MetricMode::Joint, MetricMode::Single, MetricMode::Mse, MetricMode::PerAgent, MetricMode::PerAgentScene];

    /// The name in configs, on the command line and in every file written.
    pub fn name(self) -> &'static str {
        match self {
            MetricMode::Joint => "joint",
            MetricMode::Single => "single",
            MetricMode::Mse => "mse",
            MetricMode::PerAgent => "per-agent",
            MetricMode::PerAgentScene => "per-agent-scene",
        }
    }

    /// How the split's figures weigh its parts, when the name alone does not say it.
    pub fn averaging(self) -> Option<&'static str> {
        match self {
            MetricMode::PerAgent => Some("pooled: every agent weighs the same"),
            MetricMode::PerAgentScene => Some("scene-weighted: agents within each scene, then scenes"),
            _ => None,
        }
    }

    /// Whether the mode reports both figures at one sample per scene (the one counted by the
    /// best-index histogram): figures of that sample (its collisions) are then defined.
    pub fn selects_one_sample(self) -> bool {
        matches!(self, MetricMode::Joint | MetricMode::Single | MetricMode::Mse)
    }
}

/// The name, followed by the averaging in parentheses for the per-agent modes
/// (`per-agent (pooled: every agent weighs the same)`): what is printed wherever a mode is shown.
/// Files and JSON use [`MetricMode::name`].
impl fmt::Display for MetricMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.averaging() {
            Some(how) => write!(f, "{} ({how})", self.name()),
            None => f.write_str(self.name()),
        }
    }
}

impl FromStr for MetricMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        MetricMode::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| {
            format!("unknown metric mode {s:?}; expected joint, single, mse, per-agent (pooled) or per-agent-scene")
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_text_and_serde() {
        for mode in MetricMode::ALL {
            assert_eq!(mode.name().parse::<MetricMode>(), Ok(mode));
            let json = serde_json::to_string(&mode).unwrap();
            assert_eq!(json, format!("\"{}\"", mode.name()));
            assert_eq!(serde_json::from_str::<MetricMode>(&json).unwrap(), mode);
        }
        assert!("per_agent".parse::<MetricMode>().unwrap_err().contains("per-agent-scene"));
    }

    #[test]
    fn the_averaging_is_printed_with_the_per_agent_modes() {
        assert_eq!(MetricMode::Joint.to_string(), "joint");
        assert_eq!(MetricMode::Mse.to_string(), "mse");
        assert_eq!(MetricMode::PerAgent.to_string(), "per-agent (pooled: every agent weighs the same)");
        assert!(MetricMode::PerAgentScene.to_string().starts_with("per-agent-scene (scene-weighted"));
    }
}
