use std::collections::BTreeMap;
use std::sync::Mutex;

use crate::{Fault, LlmError, Operator};

/// Running totals of a run's LLM use.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Totals {
    pub calls: u64,
    pub failed_calls: u64,
    pub prompt_tokens: u64,
    pub completion_tokens: u64,
    pub cost_usd: f64,
    pub retries: u64,
    pub faults: BTreeMap<Fault, u64>,
    pub calls_by_operator: BTreeMap<Operator, u64>,
}

/// Prices and the cost cap, shared by every client of a run.
#[derive(Debug)]
pub struct CostMeter {
    price_input_per_mtok: f64,
    price_output_per_mtok: f64,
    cap: Option<f64>,
    totals: Mutex<Totals>,
}

impl CostMeter {
    pub fn new(price_input_per_mtok: f64, price_output_per_mtok: f64, cap: Option<f64>) -> CostMeter {
        CostMeter { price_input_per_mtok, price_output_per_mtok, cap, totals: Mutex::new(Totals::default()) }
    }

    pub fn cost(&self, prompt_tokens: u64, completion_tokens: u64) -> f64 {
        (prompt_tokens as f64 * self.price_input_per_mtok + completion_tokens as f64 * self.price_output_per_mtok) / 1e6
    }

    /// Refuses a new call once the cap is reached.
    pub fn admit(&self) -> Result<(), LlmError> {
        let spent = self.totals.lock().expect("meter lock").cost_usd;
        match self.cap {
            Some(cap) if spent >= cap => Err(LlmError::CostCap { spent, cap }),
            _ => Ok(()),
        }
    }

    /// Books a finished call (`ok` = an answer came back) with the faults it met and how many of them
    /// were followed by a retry; returns its cost.
    pub fn record(
        &self,
        operator: Operator,
        prompt: u64,
        completion: u64,
        faults: &[Fault],
        retries: u64,
        ok: bool,
    ) -> f64 {
        let cost = self.cost(prompt, completion);
        let mut t = self.totals.lock().expect("meter lock");
        t.calls += 1;
        t.failed_calls += u64::from(!ok);
        t.prompt_tokens += prompt;
        t.completion_tokens += completion;
        t.cost_usd += cost;
        t.retries += retries;
        for f in faults {
            *t.faults.entry(*f).or_default() += 1;
        }
        *t.calls_by_operator.entry(operator).or_default() += 1;
        cost
    }

    /// Books a call answered from the journal (a resumed run), so totals cover the whole run.
    pub fn replay(&self, operator: Operator, response: &crate::ChatResponse) {
        let mut t = self.totals.lock().expect("meter lock");
        t.calls += 1;
        t.prompt_tokens += response.prompt_tokens;
        t.completion_tokens += response.completion_tokens;
        t.cost_usd += response.cost_usd;
        t.retries += response.faults.len() as u64;
        for f in &response.faults {
            *t.faults.entry(*f).or_default() += 1;
        }
        *t.calls_by_operator.entry(operator).or_default() += 1;
    }

    /// Books the outcome of a retried call (the answer with its prompt and completion tokens, or the
    /// error, and the faults met either way) and turns it into the caller's result.
    pub(crate) fn settle(
        &self,
        operator: Operator,
        result: crate::retry::Retried<(String, u64, u64)>,
        latency_s: f64,
    ) -> Result<crate::ChatResponse, LlmError> {
        match result {
            Ok(((content, prompt_tokens, completion_tokens), faults)) => {
                let retries = faults.len() as u64;
                let cost_usd = self.record(operator, prompt_tokens, completion_tokens, &faults, retries, true);
                Ok(crate::ChatResponse {
                    content,
                    prompt_tokens,
                    completion_tokens,
                    cost_usd,
                    attempts: retries as u32 + 1,
                    faults,
                    latency_s,
                })
            }
            Err((err, faults)) => {
                // After the last transient fault of an exhausted call nothing was retried.
                let retries = faults.len() as u64 - u64::from(matches!(err, LlmError::Exhausted { .. }));
                self.record(operator, 0, 0, &faults, retries, false);
                Err(err)
            }
        }
    }

    /// Books a failed call taken from the journal (a resumed run).
    pub fn replay_failure(&self, operator: Operator) {
        let mut t = self.totals.lock().expect("meter lock");
        t.calls += 1;
        t.failed_calls += 1;
        *t.calls_by_operator.entry(operator).or_default() += 1;
    }

    pub fn totals(&self) -> Totals {
        self.totals.lock().expect("meter lock").clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cap_refuses_once_reached() {
        let meter = CostMeter::new(1.0, 2.0, Some(0.003));
        assert!(meter.admit().is_ok());
        // 1000 prompt tokens at $1/M + 500 completion at $2/M = $0.002.
        assert!((meter.record(Operator::Init, 1000, 500, &[], 0, true) - 0.002).abs() < 1e-12);
        assert!(meter.admit().is_ok());
        meter.record(Operator::Mutation, 1000, 500, &[Fault::RateLimited], 1, true);
        let err = meter.admit().unwrap_err();
        assert!(matches!(err, LlmError::CostCap { .. }), "{err:?}");
        meter.replay_failure(Operator::Crossover);
        let t = meter.totals();
        assert_eq!((t.calls, t.failed_calls, t.retries, t.prompt_tokens), (3, 1, 1, 2000));
        assert_eq!(t.faults[&Fault::RateLimited], 1);
    }
}
