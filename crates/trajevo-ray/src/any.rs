//! [`AnyExecutor`]: the executor `[evaluator] backend` names, the local fork-server or a Ray cluster.

use std::sync::Arc;

use trajevo_python::{CandidateExecutor, Execution, ExecutorError, ForkServer, Limits, ObsBatch, Predictions};

use crate::{RayExecutor, RayPredictions};

/// The executor of `[evaluator] backend`: the local fork-server or a Ray cluster.
pub enum AnyExecutor {
    Local(ForkServer),
    Ray(Box<RayExecutor>),
}

pub enum AnyPredictions {
    Local(Box<Predictions>),
    Ray(RayPredictions),
}

impl AsRef<[f32]> for AnyPredictions {
    fn as_ref(&self) -> &[f32] {
        match self {
            AnyPredictions::Local(p) => p.as_slice(),
            AnyPredictions::Ray(p) => p.as_ref(),
        }
    }
}

impl CandidateExecutor for AnyExecutor {
    type Predictions = AnyPredictions;

    fn workers(&self) -> usize {
        match self {
            AnyExecutor::Local(e) => CandidateExecutor::workers(e),
            AnyExecutor::Ray(e) => e.workers(),
        }
    }

    async fn execute(
        &self,
        source: &str,
        batch: &Arc<ObsBatch>,
        limits: &Limits,
    ) -> Result<Execution<AnyPredictions>, ExecutorError> {
        match self {
            AnyExecutor::Local(e) => {
                let x = e.execute(source, batch, limits).await?;
                Ok(Execution {
                    outcome: x.outcome,
                    predictions: x.predictions.map(|p| AnyPredictions::Local(Box::new(p))),
                })
            }
            AnyExecutor::Ray(e) => {
                let x = e.execute(source, batch, limits).await?;
                Ok(Execution { outcome: x.outcome, predictions: x.predictions.map(AnyPredictions::Ray) })
            }
        }
    }
}
