//! The configuration of a run: one TOML file, sections `[run]`, `[data]`, `[evolution]`,
//! `[evaluator]`, `[llm]` (with `[llm.reflector]` and `[llm.mock]`).
//!
//! [`Config`] is the serde struct (unknown keys are errors); every default lives in the `Default`
//! impls of `config.rs`. [`Config::load`] reads, parses and [`Config::validate`]s a file once at
//! start-up; a [`ConfigError`] names the file, the key and its line.

pub use config::{
    CommandConfig, Config, DataConfig, EvaluatorConfig, EvolutionConfig, LlmConfig, MockConfig, Provider,
    ReflectorConfig, RunConfig,
};
pub use error::ConfigError;

mod config;
mod error;
mod llm;
