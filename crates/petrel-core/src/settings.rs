//! The error of every settings struct's `validate()` (STYLE, "Absorb next"
//! item 1; Clarabel's `SettingsError`): which field, its value, and what was
//! expected. Settings are validated wherever they enter: presets and TOML.

/// A setting out of its range.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("setting `{field}` = {value}: expected {expected}")]
pub struct SettingsError {
    /// The field, with the path of the struct it is in (`projection.slack_penalty`).
    pub field: String,
    pub value: String,
    pub expected: &'static str,
}

impl SettingsError {
    /// The same error for a field of a nested struct `prefix`.
    pub fn within(self, prefix: &str) -> Self {
        SettingsError {
            field: format!("{prefix}.{}", self.field),
            ..self
        }
    }
}

/// `Ok` when `ok`, else the error for `field = value`.
pub fn check(
    ok: bool,
    field: &str,
    value: impl std::fmt::Display,
    expected: &'static str,
) -> Result<(), SettingsError> {
    if ok {
        Ok(())
    } else {
        Err(SettingsError {
            field: field.to_string(),
            value: value.to_string(),
            expected,
        })
    }
}

/// A finite number `>= 0`.
pub fn non_negative(field: &str, x: f64) -> Result<(), SettingsError> {
    check(x.is_finite() && x >= 0.0, field, x, "a finite number >= 0")
}

/// A finite number `> 0`.
pub fn positive(field: &str, x: f64) -> Result<(), SettingsError> {
    check(x.is_finite() && x > 0.0, field, x, "a finite number > 0")
}

/// Serde for an optional setting whose default is set
/// (`#[serde(with = "crate::settings::unset")]`): `None` is written as the
/// word `"unset"`, and read back from it. TOML has no none, and a planner's
/// settings are its preset written as TOML with a config's table laid over
/// it (and sent to replicas as TOML): a `None` left out would read back as
/// the default's value (found so: every `dpcc-*` planner given a table in
/// `--config` ran D-SafeMPC's intermediate stop, not SCP to convergence).
pub mod unset {
    use serde::de::Error;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    const WORD: &str = "unset";

    pub fn serialize<S: Serializer, T: Serialize>(value: &Option<T>, s: S) -> Result<S::Ok, S::Error> {
        match value {
            Some(x) => x.serialize(s),
            None => s.serialize_str(WORD),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<Option<T>, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Either<T> {
            Set(T),
            Word(String),
        }
        match Either::<T>::deserialize(d)? {
            Either::Set(x) => Ok(Some(x)),
            Either::Word(w) if w == WORD => Ok(None),
            Either::Word(w) => Err(D::Error::custom(format!(
                "expected a number or \"{WORD}\", found \"{w}\""
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_the_field_its_value_and_the_range() {
        let e = positive("slack_penalty", -1.0).unwrap_err().within("projection");
        assert_eq!(e.field, "projection.slack_penalty");
        assert_eq!(
            e.to_string(),
            "setting `projection.slack_penalty` = -1: expected a finite number > 0"
        );
        assert!(non_negative("x", f64::NAN).is_err() && non_negative("x", 0.0).is_ok());
        assert!(positive("x", 0.0).is_err() && positive("x", f64::INFINITY).is_err());
    }
}
