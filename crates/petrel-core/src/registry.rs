//! The registry of planners: every planner by its name (DESIGN §2 Table I),
//! built from its preset with the table of that name in a TOML file laid
//! over it. The arrows run one way: the registry knows the planners, they do
//! not know it.

use crate::mpc_only::{MpcOnly, MpcOnlySettings};
use crate::mppi::{MppiSettings, SamplingMpc};
use crate::planner::{Planner, PlannerError};
use crate::projection::Projector;
use serde::{Deserialize, Serialize};

/// The planners this build knows.
pub fn planner_names() -> Vec<&'static str> {
    let names = vec!["mpc-only", "mppi", "cem"];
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
    /// The preset `base` with the table of `name` laid over it (a variant's
    /// `base` key is not a setting).
    pub fn settings<T: Serialize + serde::de::DeserializeOwned>(&self, name: &str, base: T) -> Result<T, PlannerError> {
        let Some(table) = self.tables.get(name) else {
            return Ok(base);
        };
        let mut table = table.clone();
        table.remove(VARIANT_BASE);
        let mut merged = toml::Table::try_from(&base).map_err(|e| PlannerError::InvalidSettings(e.to_string()))?;
        merge(&mut merged, &table);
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

/// The key that makes a table of the config a named variant:
/// `[dsafempc-no-guidance] base = "dsafempc"` followed by the settings that
/// differ defines a planner `dsafempc-no-guidance` (for ablations: its
/// results carry its own name).
pub const VARIANT_BASE: &str = "base";

impl PlannerConfig {
    /// The built-in planner a variant named `name` is made from, `None` for
    /// a name without a table or a table without `base`.
    pub fn variant_base(&self, name: &str) -> Option<&str> {
        self.tables.get(name)?.get(VARIANT_BASE)?.as_str()
    }

    /// The built-in planners and the variants the config defines.
    pub fn names(&self) -> Vec<String> {
        let mut v: Vec<String> = planner_names().iter().map(|s| s.to_string()).collect();
        v.extend(self.tables.keys().filter(|k| self.variant_base(k).is_some()).cloned());
        v
    }
}

fn check_tables(config: &PlannerConfig) -> Result<(), PlannerError> {
    let known = planner_names();
    for (key, table) in &config.tables {
        match table.get(VARIANT_BASE) {
            None if known.contains(&key.as_str()) => {}
            None => {
                return Err(PlannerError::InvalidSettings(format!(
                    "a table for unknown planner `{key}` (a variant needs `{VARIANT_BASE} = \"<planner>\"`)"
                )))
            }
            Some(_) if known.contains(&key.as_str()) => {
                return Err(PlannerError::InvalidSettings(format!(
                    "[{key}] is a built-in planner: it cannot be a variant (`{VARIANT_BASE}`)"
                )))
            }
            Some(toml::Value::String(b)) if known.contains(&b.as_str()) => {}
            Some(b) => {
                return Err(PlannerError::InvalidSettings(format!(
                    "[{key}] {VARIANT_BASE} = {b}: not a built-in planner (known: {})",
                    known.join(", ")
                )))
            }
        }
    }
    Ok(())
}

/// The preset of the sampling MPCs, `None` for another planner.
fn sampling_preset(base: &str) -> Option<MppiSettings> {
    match base {
        "mppi" => Some(MppiSettings::default()),
        "cem" => Some(MppiSettings::cem()),
        _ => None,
    }
}

/// The built-in planner `name` is: itself, or a variant's `base`.
fn kind<'a>(name: &'a str, config: &'a PlannerConfig) -> &'a str {
    config.variant_base(name).unwrap_or(name)
}

/// Builds planner `name` with `projector` doing the diffusion planners'
/// batch projections (the services' remote, sharded projector); `mpc-only`
/// keeps its own local projector, `mppi` and `cem` do not project.
pub fn build_with_projector(
    name: &str,
    config: &PlannerConfig,
    projector: Box<dyn Projector>,
) -> Result<Box<dyn Planner>, PlannerError> {
    #[cfg(feature = "diffusion")]
    return build_distributed(name, config, projector, None);
    #[cfg(not(feature = "diffusion"))]
    {
        let _ = projector;
        build(name, config)
    }
}

/// [`build_with_projector`], a diffusion planner's reverse process run
/// through `executor` (the services' replicas) where one is given.
#[cfg(feature = "diffusion")]
pub fn build_distributed(
    name: &str,
    config: &PlannerConfig,
    projector: Box<dyn Projector>,
    executor: Option<Box<dyn crate::diffusion::shard::ReverseExecutor>>,
) -> Result<Box<dyn Planner>, PlannerError> {
    if let Some(p) = crate::diffusion::presets::preset(kind(name, config)) {
        check_tables(config)?;
        let settings = config.settings(name, p)?;
        settings.validate()?;
        let mut planner = crate::diffusion::planner::DiffusionPlanner::with_projector(name, settings, projector)?;
        if let Some(e) = executor {
            planner.set_executor(e);
        }
        return Ok(Box::new(planner));
    }
    let _ = (projector, executor);
    build(name, config)
}

/// Builds a planner by name: a built-in one, or a variant the config defines.
pub fn build(name: &str, config: &PlannerConfig) -> Result<Box<dyn Planner>, PlannerError> {
    check_tables(config)?;
    let base = kind(name, config);
    if base == "mpc-only" {
        let settings = config.settings(name, MpcOnlySettings::default())?;
        settings.validate()?;
        return Ok(Box::new(MpcOnly::new(settings).named(name)));
    }
    if let Some(preset) = sampling_preset(base) {
        let settings = config.settings(name, preset)?;
        settings.validate()?;
        return Ok(Box::new(SamplingMpc::new(name, settings)));
    }
    #[cfg(feature = "diffusion")]
    if let Some(p) = crate::diffusion::presets::preset(base) {
        let settings = config.settings(name, p)?;
        settings.validate()?;
        return Ok(Box::new(crate::diffusion::planner::DiffusionPlanner::new(
            name, settings,
        )?));
    }
    Err(PlannerError::Unknown {
        name: name.to_string(),
        known: config.names().join(", "),
    })
}

/// The numeric value of setting `key` (a dotted path, e.g. `candidates` or
/// `margins.tightening`) in planner `name`'s settings, `None` where its
/// settings have no number there (for plots against a setting).
pub fn setting_value(name: &str, config: &PlannerConfig, key: &str) -> Result<Option<f64>, PlannerError> {
    check_tables(config)?;
    let base = kind(name, config);
    let table = |t: Result<toml::Table, toml::ser::Error>| t.map_err(|e| PlannerError::InvalidSettings(e.to_string()));
    let settings: toml::Table = if base == "mpc-only" {
        table(toml::Table::try_from(
            config.settings(name, MpcOnlySettings::default())?,
        ))?
    } else if let Some(preset) = sampling_preset(base) {
        table(toml::Table::try_from(config.settings(name, preset)?))?
    } else {
        #[cfg(feature = "diffusion")]
        match crate::diffusion::presets::preset(base) {
            Some(p) => table(toml::Table::try_from(config.settings(name, p)?))?,
            None => return Ok(None),
        }
        #[cfg(not(feature = "diffusion"))]
        return Ok(None);
    };
    let mut at = &toml::Value::Table(settings);
    for part in key.split('.') {
        match at.get(part) {
            Some(v) => at = v,
            None => return Ok(None),
        }
    }
    Ok(match at {
        toml::Value::Integer(i) => Some(*i as f64),
        toml::Value::Float(x) => Some(*x),
        _ => None,
    })
}

/// What one planning call of `name` computes, from its settings: the
/// projections (QPs of the SCP, each up to `scp_iterations`) or the
/// rollouts. For the tables, so every row says what it paid for.
pub fn work_per_action(name: &str, config: &PlannerConfig) -> Result<String, PlannerError> {
    check_tables(config)?;
    let base = kind(name, config);
    if base == "mpc-only" {
        let s = config.settings(name, MpcOnlySettings::default())?;
        return Ok(format!(
            "1 projection (a 2nd from the line when the shifted plan fails), SCP ≤ {}",
            s.projection.scp_iterations
        ));
    }
    if let Some(preset) = sampling_preset(base) {
        let s = config.settings(name, preset)?;
        return Ok(format!(
            "{} rollouts ({} × {}), no projection",
            s.samples - s.samples % s.iterations,
            s.iterations,
            s.samples / s.iterations
        ));
    }
    #[cfg(feature = "diffusion")]
    if let Some(p) = crate::diffusion::presets::preset(base) {
        let s = config.settings(name, p)?;
        let steps = (1..=s.steps)
            .filter(|i| s.projection_mode.acts_at(*i, s.threshold_step()))
            .count();
        let mut scp = match s.intermediate_scp_iterations {
            Some(n) if steps > 1 => format!("SCP ≤ {n}, the last ≤ {}", s.projection.scp_iterations),
            _ => format!("SCP ≤ {}", s.projection.scp_iterations),
        };
        match s.intermediate_convergence_tolerance {
            Some(t) if steps > 1 && t >= 1e3 => scp.push_str(", the intermediate ones stop when feasible"),
            Some(t) if steps > 1 => scp.push_str(&format!(", the intermediate ones converged at {t} m")),
            _ => {}
        }
        let fed = if s.feed_back_projection || steps == 0 {
            ""
        } else {
            ", not fed back"
        };
        return Ok(match steps {
            0 => format!("{} denoising steps × B {}, no projection", s.steps, s.candidates),
            _ => format!(
                "{} projections (B {} × {steps} of {} steps{fed}), {scp}",
                s.candidates * steps,
                s.candidates,
                s.steps
            ),
        });
    }
    Err(PlannerError::Unknown {
        name: name.to_string(),
        known: config.names().join(", "),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(text: &str) -> PlannerConfig {
        toml::from_str(text).expect("a planner config")
    }

    /// A planner given a table in the config is its preset with the table
    /// laid over it, through TOML: an empty table, or one setting a value
    /// to what it is, changes nothing (this failed for the `dpcc-*`
    /// presets, whose unset `intermediate_convergence_tolerance` read back
    /// as D-SafeMPC's default), and `"unset"` unsets.
    #[cfg(feature = "diffusion")]
    #[test]
    fn a_table_over_a_preset_keeps_every_setting_it_does_not_name() {
        let mut checked = 0;
        for name in planner_names() {
            let Some(p) = crate::diffusion::presets::preset(name) else {
                continue;
            };
            for text in [
                format!("[{name}]\n"),
                format!("[{name}]\nprojection_threads = {}\n", p.projection_threads),
            ] {
                let got = config(&text).settings(name, p.clone()).expect("the settings");
                assert_eq!(got, p, "{name}: {text}");
            }
            checked += 1;
        }
        assert!(checked >= 10, "only {checked} presets");
        let d = crate::diffusion::presets::preset("dsafempc").unwrap();
        assert!(d.intermediate_convergence_tolerance.is_some());
        let got = config("[dsafempc]\nintermediate_convergence_tolerance = \"unset\"")
            .settings("dsafempc", d.clone())
            .unwrap();
        assert_eq!(got.intermediate_convergence_tolerance, None);
        let e = config("[dsafempc]\nintermediate_convergence_tolerance = \"off\"")
            .settings("dsafempc", d)
            .unwrap_err();
        assert!(e.to_string().contains("intermediate_convergence_tolerance"), "{e}");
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

    #[test]
    fn a_variant_is_its_base_with_its_own_settings_and_its_own_name() {
        let c = config("[wide]\nbase = \"mpc-only\"\nhorizon = 12\n[mpc-only]\nhorizon = 20\n[many]\nbase = \"mppi\"\nsamples = 64");
        let p = build("wide", &c).expect("the variant builds");
        assert_eq!((p.name(), p.horizon()), ("wide", 12));
        let p = build("mpc-only", &c).unwrap();
        assert_eq!((p.name(), p.horizon()), ("mpc-only", 20));
        assert_eq!(build("many", &c).unwrap().name(), "many");
        assert!(c.names().contains(&"wide".to_string()) && c.names().contains(&"many".to_string()));
        // Its settings are checked like the base's, with the field named.
        let e = build("wide", &config("[wide]\nbase = \"mpc-only\"\nhorizon = 0"))
            .err()
            .unwrap();
        assert!(e.to_string().contains("`horizon` = 0"), "{e}");
        for (text, says) in [
            ("[wide]\nbase = \"no-such\"", "not a built-in planner"),
            ("[mpc-only]\nbase = \"mppi\"", "cannot be a variant"),
            ("[wide]\nbase = 3", "not a built-in planner"),
        ] {
            let e = build("mpc-only", &config(text)).err().expect(text);
            assert!(e.to_string().contains(says), "{text}: {e}");
        }
        // What a call computes follows the variant's settings.
        let c = config(
            "[half]\nbase = \"dsafempc\"\nprojection_mode = \"threshold\"\n[b4]\nbase = \"dsafempc\"\ncandidates = 4",
        );
        #[cfg(feature = "diffusion")]
        {
            assert!(work_per_action("dsafempc", &c).unwrap().starts_with("160 projections"));
            assert!(work_per_action("half", &c).unwrap().starts_with("80 projections"));
            assert!(work_per_action("b4", &c)
                .unwrap()
                .starts_with("80 projections (B 4 × 20"));
            assert!(work_per_action("post-proc", &c).unwrap().starts_with("8 projections"));
            assert!(work_per_action("diffuser", &c).unwrap().contains("no projection"));
        }
        assert!(work_per_action("mppi", &c).unwrap().starts_with("1000 rollouts"));
        #[cfg(feature = "diffusion")]
        {
            assert_eq!(setting_value("b4", &c, "candidates").unwrap(), Some(4.0));
            assert_eq!(setting_value("dsafempc", &c, "candidates").unwrap(), Some(8.0));
            assert_eq!(
                setting_value("dpcc-r-tight", &c, "margins.tightening").unwrap(),
                Some(0.1)
            );
        }
        assert_eq!(setting_value("mppi", &c, "candidates").unwrap(), None);
        assert_eq!(setting_value("mppi", &c, "samples").unwrap(), Some(1000.0));
        assert!(work_per_action("cem", &c)
            .unwrap()
            .starts_with("1000 rollouts (4 × 250)"));
        let c = config("[wide]\nbase = \"mpc-only\"\nhorizon = 12\n[mpc-only]\nhorizon = 20\n[many]\nbase = \"mppi\"\nsamples = 64");
        // A name neither built in nor defined lists the variants among the known.
        let e = build("nope", &c).err().unwrap();
        assert!(e.to_string().contains("wide"), "{e}");
    }
}
