//! `provider = "command"`: any local program answers.

use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::io::AsyncWriteExt;
use tokio::sync::Semaphore;
use trajevo_config::LlmConfig;

use crate::retry::{AttemptError, with_retries};
use crate::{ChatRequest, ChatResponse, CostMeter, Fault, LlmClient, LlmError, RetryPolicy};

/// Runs the configured command once per call (retried like HTTP faults).
#[derive(Debug, Clone)]
pub struct CommandClient {
    argv: Vec<String>,
    env: Vec<(String, String)>,
    timeout: Duration,
    policy: RetryPolicy,
    permits: Arc<Semaphore>,
    meter: Arc<CostMeter>,
    max_response_bytes: usize,
}

impl CommandClient {
    pub fn new(config: &LlmConfig, meter: Arc<CostMeter>) -> Result<CommandClient, LlmError> {
        let command = config.command.as_ref().filter(|c| !c.argv.is_empty()).ok_or_else(|| {
            LlmError::Setup("provider = \"command\" needs [llm.command] argv = [\"program\", ...]".into())
        })?;
        Ok(CommandClient {
            argv: command.argv.clone(),
            env: command.env.iter().map(|(k, v)| (k.clone(), v.clone())).collect(),
            timeout: Duration::from_secs_f64(config.request_timeout_s),
            policy: RetryPolicy::new(config.max_retries),
            permits: Arc::new(Semaphore::new(config.max_concurrency.max(1))),
            meter,
            max_response_bytes: config.max_response_bytes,
        })
    }

    pub fn with_policy(mut self, policy: RetryPolicy) -> CommandClient {
        self.policy = policy;
        self
    }

    async fn attempt(&self, request: &ChatRequest) -> Result<String, AttemptError> {
        let failed =
            |message: String| AttemptError::Transient { fault: Fault::CommandFailed, retry_after: None, message };
        let mut child = tokio::process::Command::new(&self.argv[0])
            .args(&self.argv[1..])
            .envs(self.env.iter().cloned())
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .kill_on_drop(true)
            .spawn()
            .map_err(|e| {
                AttemptError::Fatal(LlmError::Setup(format!(
                    "cannot run {:?} (llm.command.argv): {e}; check the program name and PATH",
                    self.argv[0]
                )))
            })?;
        let body = serde_json::json!({
            "messages": request.messages,
            "model": request.model,
            "temperature": request.temperature,
            "operator": request.operator,
        });
        let mut stdin = child.stdin.take().expect("piped");
        let input = serde_json::to_vec(&body).expect("request serialises");
        // A program that does not read its input must not block us: write, then close.
        let writer = tokio::spawn(async move {
            let _ = stdin.write_all(&input).await;
        });
        let output = match tokio::time::timeout(self.timeout, child.wait_with_output()).await {
            Ok(Ok(output)) => output,
            Ok(Err(e)) => return Err(failed(format!("waiting for the command: {e}"))),
            Err(_) => {
                return Err(AttemptError::Transient {
                    fault: Fault::Timeout,
                    retry_after: None,
                    message: format!("the command gave no answer within {:.0} s", self.timeout.as_secs_f64()),
                });
            }
        };
        writer.abort();
        let stderr = String::from_utf8_lossy(&output.stderr);
        let stderr: String = stderr.chars().rev().take(2000).collect::<Vec<_>>().into_iter().rev().collect();
        if !output.status.success() {
            return Err(failed(format!("the command exited with {}; its stderr: {}", output.status, stderr.trim())));
        }
        if output.stdout.len() > self.max_response_bytes {
            return Err(AttemptError::Transient {
                fault: Fault::TooLarge,
                retry_after: None,
                message: format!("the command printed more than {} bytes", self.max_response_bytes),
            });
        }
        let text = String::from_utf8_lossy(&output.stdout).into_owned();
        if text.trim().is_empty() {
            return Err(failed(format!("the command printed nothing; its stderr: {}", stderr.trim())));
        }
        Ok(text)
    }
}

impl LlmClient for CommandClient {
    async fn chat(&self, request: ChatRequest) -> Result<ChatResponse, LlmError> {
        let _permit = self.permits.acquire().await.expect("semaphore never closed");
        self.meter.admit()?;
        let started = Instant::now();
        let result = with_retries(&self.policy, |_| self.attempt(&request)).await;
        // A command reports no usage: estimate tokens as characters / 4 (for the cost report).
        let prompt_tokens: u64 = request.messages.iter().map(|m| m.content.len() as u64 / 4).sum();
        let result = result.map(|(content, faults)| {
            let completion_tokens = content.len() as u64 / 4;
            ((content, prompt_tokens, completion_tokens), faults)
        });
        self.meter.settle(request.operator, result, started.elapsed().as_secs_f64())
    }
}
