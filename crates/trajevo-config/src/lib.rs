//! The configuration of a run: one TOML file, sections `[run]`, `[data]`, `[evolution]`,
//! `[evaluator]`, `[llm]` (with `[llm.reflector]` and `[llm.mock]`).
//!
//! Two forms, like options and settings: [`ConfigFile`] is what the user writes (serde, unknown keys
//! are errors, every key optional, paths as written); [`Config`] is what a run uses, made by the one
//! [`Config::resolve`]: validated, `run.split` required, every path absolute. Every default lives in
//! the `Default` impls of `config.rs`. [`Config::load`] reads, parses, validates and resolves a file
//! once at start-up; a [`ConfigError`] names the file, the key and its line.

pub use config::{
    Backend, CommandConfig, Config, ConfigFile, DataConfig, Dataset, EvaluatorConfig, EvolutionConfig, LlmConfig,
    MockConfig, Objective, Provider, RayConfig, ReflectorConfig, RunConfig, RunOptions, Validation,
};
pub use error::ConfigError;

mod config;
mod error;
mod llm;
