//! The registry of planners: every planner by its name (DESIGN §2 Table I),
//! built from its preset with the table of that name in a TOML file laid
//! over it. The arrows run one way: the registry knows the planners, they do
//! not know it.

use crate::mpc_only::{MpcOnly, MpcOnlySettings};
use crate::planner::{Planner, PlannerError};
use crate::projection::Projector;
use serde::{Deserialize, Serialize};

/// The planners this build knows.
pub fn planner_names() -> Vec<&'static str> {
    let names = vec!["mpc-only"];
    #[cfg(feature = "diffusion")]
    let names = [names.as_slice(), crate::diffusion::presets::DIFFUSION_PLANNERS].concat();
    names
}

/// Settings of every planner, readable from one TOML file: a table per
/// planner name, each field optional over the planner's preset.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PlannerConfig {
    #[serde(flatten)]
    pub tables: std::collections::BTreeMap<String, toml::Table>,
}

impl PlannerConfig {
    /// The preset `base` with the table of `name` laid over it.
    pub fn settings<T: Serialize + serde::de::DeserializeOwned>(&self, name: &str, base: T) -> Result<T, PlannerError> {
        let Some(table) = self.tables.get(name) else {
            return Ok(base);
        };
        let mut merged = toml::Table::try_from(&base).map_err(|e| PlannerError::InvalidSettings(e.to_string()))?;
        merge(&mut merged, table);
        toml::Value::Table(merged)
            .try_into()
            .map_err(|e: toml::de::Error| PlannerError::InvalidSettings(format!("[{name}]: {}", e.to_string().trim())))
    }
}

fn merge(into: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (into.get_mut(k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            _ => {
                into.insert(k.clone(), v.clone());
            }
        }
    }
}

fn check_tables(config: &PlannerConfig) -> Result<(), PlannerError> {
    for key in config.tables.keys() {
        if !planner_names().contains(&key.as_str()) {
            return Err(PlannerError::InvalidSettings(format!(
                "a table for unknown planner `{key}`"
            )));
        }
    }
    Ok(())
}

/// Builds planner `name` with `projector` doing the diffusion planners'
/// batch projections (the services' remote, sharded projector); `mpc-only`
/// keeps its own local projector.
pub fn build_with_projector(
    name: &str,
    config: &PlannerConfig,
    projector: Box<dyn Projector>,
) -> Result<Box<dyn Planner>, PlannerError> {
    #[cfg(feature = "diffusion")]
    if let Some(p) = crate::diffusion::presets::preset(name) {
        check_tables(config)?;
        let settings = config.settings(name, p)?;
        settings.validate()?;
        return Ok(Box::new(crate::diffusion::planner::DiffusionPlanner::with_projector(
            name, settings, projector,
        )?));
    }
    let _ = projector;
    build(name, config)
}

/// Builds a planner by name.
pub fn build(name: &str, config: &PlannerConfig) -> Result<Box<dyn Planner>, PlannerError> {
    check_tables(config)?;
    if name == "mpc-only" {
        let settings = config.settings(name, MpcOnlySettings::default())?;
        settings.validate()?;
        return Ok(Box::new(MpcOnly::new(settings)));
    }
    #[cfg(feature = "diffusion")]
    if let Some(p) = crate::diffusion::presets::preset(name) {
        let settings = config.settings(name, p)?;
        settings.validate()?;
        return Ok(Box::new(crate::diffusion::planner::DiffusionPlanner::new(
            name, settings,
        )?));
    }
    Err(PlannerError::Unknown {
        name: name.to_string(),
        known: planner_names().join(", "),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(text: &str) -> PlannerConfig {
        toml::from_str(text).expect("a planner config")
    }

    #[test]
    fn settings_from_toml_are_validated_with_the_field_named() {
        assert!(build("mpc-only", &PlannerConfig::default()).is_ok());
        let e = build("mpc-only", &config("[mpc-only]\nprojection = { slack_penalty = -1.0 }"))
            .err()
            .expect("a negative slack penalty was accepted");
        match e {
            PlannerError::Settings(s) => assert_eq!(s.field, "projection.slack_penalty"),
            e => panic!("{e}"),
        }
        let e = build("mpc-only", &config("[mpc-only]\nhorizon = 0"))
            .err()
            .expect("H = 0");
        assert!(e.to_string().contains("`horizon` = 0"), "{e}");
    }

    #[test]
    fn unknown_names_and_tables_are_refused() {
        assert!(matches!(
            build("no-such", &PlannerConfig::default()),
            Err(PlannerError::Unknown { .. })
        ));
        assert!(matches!(
            build("mpc-only", &config("[no-such]\nhorizon = 8")),
            Err(PlannerError::InvalidSettings(_))
        ));
        assert!(planner_names().contains(&"mpc-only"));
    }
}
