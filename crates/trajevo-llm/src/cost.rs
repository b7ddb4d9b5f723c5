use std::collections::BTreeMap;
use std::sync::Mutex;

use crate::{Fault, LlmError, Spent};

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
    /// Calls per [`crate::ChatRequest::label`].
    pub calls_by_label: BTreeMap<String, u64>,
    /// Calls whose tokens are estimates (the provider reported no usage).
    #[serde(default)]
    pub estimated_calls: u64,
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
    /// were followed by a retry (`estimated`: its tokens are estimates); returns its cost.
    #[allow(clippy::too_many_arguments)]
    pub fn record(
        &self,
        label: &str,
        prompt: u64,
        completion: u64,
        faults: &[Fault],
        retries: u64,
        ok: bool,
        estimated: bool,
    ) -> f64 {
        let cost = self.cost(prompt, completion);
        let mut t = self.totals.lock().expect("meter lock");
        t.calls += 1;
        t.failed_calls += u64::from(!ok);
        t.estimated_calls += u64::from(estimated);
        t.prompt_tokens += prompt;
        t.completion_tokens += completion;
        t.cost_usd += cost;
        t.retries += retries;
        for f in faults {
            *t.faults.entry(*f).or_default() += 1;
        }
        *t.calls_by_label.entry(label.to_string()).or_default() += 1;
        cost
    }

    /// Books a call answered from the journal (a resumed run), so totals cover the whole run.
    pub fn replay(&self, label: &str, response: &crate::ChatResponse) {
        self.replay_spent(label, &response.spent(), true);
    }

    /// Books a failed call taken from the journal (a resumed run), with the attempts, faults and
    /// tokens it had.
    pub fn replay_failure(&self, label: &str, spent: &Spent) {
        self.replay_spent(label, spent, false);
    }

    fn replay_spent(&self, label: &str, spent: &Spent, ok: bool) {
        let mut t = self.totals.lock().expect("meter lock");
        t.calls += 1;
        t.failed_calls += u64::from(!ok);
        t.estimated_calls += u64::from(spent.tokens_estimated);
        t.prompt_tokens += spent.prompt_tokens;
        t.completion_tokens += spent.completion_tokens;
        t.cost_usd += spent.cost_usd;
        // Every attempt but the last was followed by a retry (journals from before attempts were
        // recorded for failed calls say 0: no retry).
        t.retries += u64::from(spent.attempts.saturating_sub(1));
        for f in &spent.faults {
            *t.faults.entry(*f).or_default() += 1;
        }
        *t.calls_by_label.entry(label.to_string()).or_default() += 1;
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
        assert!((meter.record("init", 1000, 500, &[], 0, true, false) - 0.002).abs() < 1e-12);
        assert!(meter.admit().is_ok());
        meter.record("mutation", 1000, 500, &[Fault::RateLimited], 1, true, true);
        let err = meter.admit().unwrap_err();
        assert!(matches!(err, LlmError::CostCap { .. }), "{err:?}");
        let failed = Spent { attempts: 2, faults: vec![Fault::ServerError, Fault::ServerError], ..Spent::default() };
        meter.replay_failure("crossover", &failed);
        let t = meter.totals();
        assert_eq!((t.calls, t.failed_calls, t.retries, t.prompt_tokens, t.estimated_calls), (3, 1, 2, 2000, 1));
        assert_eq!((t.faults[&Fault::RateLimited], t.faults[&Fault::ServerError]), (1, 2));
    }
}
