//! The `[llm]` and `[llm.mock]` sections as the options `trajevo-llm` takes: the one place that maps
//! config keys to client options. (The LLM crate knows no config format; its option types are its
//! own, and the defaults of these keys are theirs.)

use trajevo_llm::{ClientOptions, CommandOptions, MockOptions};

use crate::{CommandConfig, LlmConfig, MockConfig};

impl From<&LlmConfig> for ClientOptions {
    fn from(c: &LlmConfig) -> ClientOptions {
        ClientOptions {
            base_url: c.base_url.clone(),
            api_key_env: c.api_key_env.clone(),
            max_concurrency: c.max_concurrency,
            request_timeout_s: c.request_timeout_s,
            stream_idle_timeout_s: c.stream_idle_timeout_s,
            max_retries: c.max_retries,
            max_response_bytes: c.max_response_bytes,
            stream: c.stream,
            max_tokens: c.max_tokens,
            max_retry_after_s: c.max_retry_after_s,
            max_failed_calls_in_row: c.max_failed_calls_in_row,
            command: c.command.as_ref().map(CommandOptions::from),
        }
    }
}

impl From<&CommandConfig> for CommandOptions {
    fn from(c: &CommandConfig) -> CommandOptions {
        CommandOptions { argv: c.argv.clone(), env: c.env.clone() }
    }
}

impl From<&MockConfig> for MockOptions {
    fn from(c: &MockConfig) -> MockOptions {
        let MockConfig {
            seed,
            latency_ms,
            rate_429,
            retry_after_s,
            rate_500,
            rate_slow,
            slow_ms,
            rate_malformed,
            rate_reset,
            rate_empty_choices,
            rate_oversize,
            rate_no_code,
        } = *c;
        MockOptions {
            seed,
            latency_ms,
            rate_429,
            retry_after_s,
            rate_500,
            rate_slow,
            slow_ms,
            rate_malformed,
            rate_reset,
            rate_empty_choices,
            rate_oversize,
            rate_no_code,
        }
    }
}

impl From<&MockOptions> for MockConfig {
    fn from(o: &MockOptions) -> MockConfig {
        let MockOptions {
            seed,
            latency_ms,
            rate_429,
            retry_after_s,
            rate_500,
            rate_slow,
            slow_ms,
            rate_malformed,
            rate_reset,
            rate_empty_choices,
            rate_oversize,
            rate_no_code,
        } = *o;
        MockConfig {
            seed,
            latency_ms,
            rate_429,
            retry_after_s,
            rate_500,
            rate_slow,
            slow_ms,
            rate_malformed,
            rate_reset,
            rate_empty_choices,
            rate_oversize,
            rate_no_code,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_reaches_the_options() {
        let config = LlmConfig {
            base_url: "http://b/v1".into(),
            api_key_env: "K".into(),
            max_concurrency: 3,
            request_timeout_s: 7.5,
            stream_idle_timeout_s: 2.5,
            max_retries: 2,
            max_response_bytes: 99,
            stream: true,
            max_tokens: Some(11),
            max_retry_after_s: 13.0,
            max_failed_calls_in_row: 17,
            command: Some(CommandConfig { argv: vec!["p".into()], env: [("A".into(), "1".into())].into() }),
            ..LlmConfig::default()
        };
        let o = ClientOptions::from(&config);
        assert_eq!(
            o,
            ClientOptions {
                base_url: "http://b/v1".into(),
                api_key_env: "K".into(),
                max_concurrency: 3,
                request_timeout_s: 7.5,
                stream_idle_timeout_s: 2.5,
                max_retries: 2,
                max_response_bytes: 99,
                stream: true,
                max_tokens: Some(11),
                max_retry_after_s: 13.0,
                max_failed_calls_in_row: 17,
                command: Some(CommandOptions { argv: vec!["p".into()], env: [("A".into(), "1".into())].into() }),
            }
        );
    }

    #[test]
    fn the_defaults_are_the_llm_crates() {
        let (config, options) = (LlmConfig::default(), ClientOptions::default());
        assert_eq!(ClientOptions::from(&config), options);
        assert_eq!(MockOptions::from(&MockConfig::default()), MockOptions::default());
        let mock = MockOptions { seed: 5, rate_reset: 0.25, ..MockOptions::default() };
        assert_eq!(MockOptions::from(&MockConfig::from(&mock)), mock);
    }
}
