//! A stage's settings: the shipped file under `configs/stages/`, then a file given with
//! `--settings`, then flags, then `--set key=value` (what `poserefer ctl start --set` passes),
//! each over the one before. Unknown keys are errors that name the key and the stage.

use std::path::Path;

use serde::de::DeserializeOwned;

/// Settings that could not be read or do not fit the stage.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    #[error("{stage}: {what}: {message}")]
    Invalid {
        stage: String,
        what: String,
        message: String,
    },
}

fn invalid(stage: &str, what: impl Into<String>, message: impl ToString) -> SettingsError {
    SettingsError::Invalid {
        stage: stage.into(),
        what: what.into(),
        message: message.to_string(),
    }
}

/// A `key=value` override: the value is read as TOML (`2`, `true`, `"x"`, `[1, 2]`) and, if
/// it is not valid TOML, taken as a string (`config=PT`).
pub fn parse_set(stage: &str, kv: &str) -> Result<(String, toml::Value), SettingsError> {
    let Some((k, v)) = kv.split_once('=') else {
        return Err(invalid(
            stage,
            format!("--set {kv:?}"),
            "expected key=value",
        ));
    };
    let k = k.trim();
    if k.is_empty() {
        return Err(invalid(stage, format!("--set {kv:?}"), "empty key"));
    }
    let v = v.trim();
    let value = toml::from_str::<toml::Table>(&format!("v = {v}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(v.to_string()));
    Ok((k.to_string(), value))
}

/// A stage's flags as setting overrides: each flag given becomes `key = value`.
#[derive(Debug, Default)]
pub struct Flags(Vec<(String, toml::Value)>);

impl Flags {
    /// A text or path flag.
    pub fn text(mut self, key: &str, value: Option<impl std::fmt::Display>) -> Self {
        if let Some(v) = value {
            self.0
                .push((key.into(), toml::Value::String(v.to_string())));
        }
        self
    }

    /// A number flag.
    pub fn float(mut self, key: &str, value: Option<f64>) -> Self {
        if let Some(v) = value {
            self.0.push((key.into(), toml::Value::Float(v)));
        }
        self
    }

    /// A switch: set when given, the shipped value otherwise.
    pub fn switch(mut self, key: &str, on: bool) -> Self {
        if on {
            self.0.push((key.into(), toml::Value::Boolean(true)));
        }
        self
    }

    pub fn into_vec(self) -> Vec<(String, toml::Value)> {
        self.0
    }
}

/// Resolves a stage's settings from its layers, lowest first.
pub fn resolve<S: DeserializeOwned>(
    stage: &str,
    shipped: &str,
    file: Option<&Path>,
    overrides: &[(String, toml::Value)],
) -> Result<(S, toml::Table), SettingsError> {
    let mut table: toml::Table =
        toml::from_str(shipped).map_err(|e| invalid(stage, "shipped settings", e))?;
    if let Some(path) = file {
        let text = std::fs::read_to_string(path)
            .map_err(|e| invalid(stage, path.display().to_string(), e))?;
        let t: toml::Table =
            toml::from_str(&text).map_err(|e| invalid(stage, path.display().to_string(), e))?;
        table.extend(t);
    }
    for (k, v) in overrides {
        if !table.contains_key(k) {
            let keys: Vec<&str> = table.keys().map(String::as_str).collect();
            return Err(invalid(
                stage,
                format!("setting {k:?}"),
                format!("no such setting (settings: {})", keys.join(", ")),
            ));
        }
        table.insert(k.clone(), v.clone());
    }
    check_numbers(stage, &table)?;
    let s = toml::Value::Table(table.clone())
        .try_into()
        .map_err(|e: toml::de::Error| invalid(stage, "settings", e))?;
    Ok((s, table))
}

/// Every number of a stage's settings is finite, and the durations (`*_s`, `*_ms`) and the
/// speed are not negative: a stage turns them into `Duration`s and sleeps, where `inf` or
/// `-1` would panic or never wake.
fn check_numbers(stage: &str, table: &toml::Table) -> Result<(), SettingsError> {
    for (k, v) in table {
        let x = match v {
            toml::Value::Float(x) => *x,
            toml::Value::Integer(i) => *i as f64,
            _ => continue,
        };
        if !x.is_finite() {
            return Err(invalid(
                stage,
                format!("setting {k:?}"),
                format!("{x} is not a finite number"),
            ));
        }
        let duration = k.ends_with("_s") || k.ends_with("_ms") || k == "speed";
        if duration && x < 0.0 {
            return Err(invalid(
                stage,
                format!("setting {k:?}"),
                format!("{x} is negative (a duration or a speed is 0 or more)"),
            ));
        }
        // Beyond a day a wait is a mistake, and `Duration::from_secs_f64` panics past u64.
        if duration && k != "speed" && x > 86_400.0 * if k.ends_with("_ms") { 1000.0 } else { 1.0 }
        {
            return Err(invalid(
                stage,
                format!("setting {k:?}"),
                format!("{x} is more than a day"),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn non_finite_and_negative_durations_are_refused_with_their_key() {
        #[derive(Debug, serde::Deserialize)]
        struct P {
            #[allow(dead_code)]
            report_period_s: f64,
        }
        let shipped = "report_period_s = 2.0";
        for bad in ["inf", "nan", "-1.0", "1e12"] {
            let set = parse_set("scorer", &format!("report_period_s={bad}")).unwrap();
            let e = resolve::<P>("scorer", shipped, None, &[set])
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("report_period_s") && e.contains("scorer"),
                "{bad}: {e}"
            );
        }
        let ok = parse_set("scorer", "report_period_s=0.5").unwrap();
        assert!(resolve::<P>("scorer", shipped, None, &[ok]).is_ok());
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct S {
        speed: f64,
        config: String,
    }

    const SHIPPED: &str = "speed = 1.0\nconfig = \"PT_minilm\"\n";

    #[test]
    fn layers_apply_in_order_and_values_are_typed() {
        let sets = [
            parse_set("x", "speed=0").unwrap(),
            parse_set("x", "config=PT").unwrap(),
        ];
        let (s, _): (S, _) = resolve("x", SHIPPED, None, &sets).unwrap();
        assert_eq!(s.speed, 0.0);
        assert_eq!(s.config, "PT");
    }

    #[test]
    fn unknown_keys_and_bad_values_name_what_is_wrong() {
        let e = resolve::<S>(
            "fusion",
            SHIPPED,
            None,
            &[parse_set("fusion", "sped=2").unwrap()],
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("fusion") && e.contains("sped") && e.contains("speed"),
            "{e}"
        );
        let e = resolve::<S>(
            "fusion",
            SHIPPED,
            None,
            &[parse_set("fusion", "speed=fast").unwrap()],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("speed") || e.contains("float"), "{e}");
        assert!(parse_set("fusion", "novalue").is_err());
    }
}
