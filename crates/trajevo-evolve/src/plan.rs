use trajevo_config::Config;

/// What a config's budget implies, for `--dry-run`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Plan {
    pub generations: u32,
    /// Candidates evaluated on the fitness scenes (seed included).
    pub evaluations: u32,
    pub llm_calls: u32,
    /// Finalists scored on the validation part (at most; fewer when fewer distinct codes scored).
    pub validation_evaluations: u32,
    /// Evaluations of the final best on the test part.
    pub test_evaluations: u32,
}

/// A generation is started while fewer than `budget` candidates exist and then completed, as in the
/// published runs (budget 50 → 3 generations, 54 candidates). Assumes every pair can be formed.
pub fn plan(config: &Config) -> Plan {
    let e = &config.evolution;
    let mut evaluations = 1 + e.init_pop_size as u32;
    let mut llm_calls = e.init_pop_size as u32;
    let mut generations = 0;
    while evaluations < config.run.budget {
        generations += 1;
        evaluations += (e.pop_size + config.mutants()) as u32;
        llm_calls += (2 * e.pop_size + 1 + config.mutants()) as u32;
    }
    let validation_evaluations = match e.validation {
        trajevo_config::Validation::Val => e.validation_top as u32,
        trajevo_config::Validation::None => 0,
    };
    Plan { generations, evaluations, llm_calls, validation_evaluations, test_evaluations: 1 }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

    #[test]
    fn published_budget_gives_three_generations() {
        let config = Config::parse("[run]\nsplit = \"eth\"\n", Path::new("c")).unwrap();
        let published = Plan {
            generations: 3,
            evaluations: 54,
            llm_calls: 8 + 3 * 26,
            validation_evaluations: 5,
            test_evaluations: 1,
        };
        assert_eq!(plan(&config), published);
        let small = Config::parse("[run]\nsplit = \"eth\"\nbudget = 30\n", Path::new("c")).unwrap();
        assert_eq!(plan(&small).generations, 2);
    }
}
