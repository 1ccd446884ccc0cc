//! The environments, and [`EnvConfig`]: every environment by name with its configuration.
//!
//! To add an environment: a module with a `Config` (serde, `deny_unknown_fields`,
//! `default`, a `max_steps` field, `validate`) and a type implementing
//! [`Environment`]; then one variant and one arm in each `match` below.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::config::ConfigError;
use crate::env::Environment;

/// An environment kind with its configuration.
#[derive(Clone, Debug, PartialEq)]
pub enum EnvConfig {}

impl EnvConfig {
    /// The names `gprl` accepts for `run.env`, in the order `gprl presets` lists them.
    pub const NAMES: &'static [&'static str] = &[];

    /// Read the configuration of the environment called `name` from `table`.
    pub fn from_table<'de, D: Deserializer<'de>>(name: &str, _table: D) -> Result<Self, D::Error> {
        Err(serde::de::Error::custom(format!(
            "unknown environment `{name}` (known: {})",
            Self::NAMES.join(", ")
        )))
    }

    pub fn name(&self) -> &'static str {
        match *self {}
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        match *self {}
    }

    /// The step limit of an episode.
    pub fn max_steps(&self) -> usize {
        match *self {}
    }

    /// A fresh environment; `max_steps` overrides the configured step limit (evaluation
    /// uses its own cap).
    pub fn build(&self, _max_steps: Option<usize>) -> Box<dyn Environment> {
        match *self {}
    }
}

impl Serialize for EnvConfig {
    /// Only the inner configuration: the name is stored beside it as `run.env`.
    fn serialize<S: Serializer>(&self, _serializer: S) -> Result<S::Ok, S::Error> {
        match *self {}
    }
}

impl<'de> Deserialize<'de> for EnvConfig {
    fn deserialize<D: Deserializer<'de>>(_deserializer: D) -> Result<Self, D::Error> {
        Err(serde::de::Error::custom(
            "an EnvConfig is read with EnvConfig::from_table",
        ))
    }
}
