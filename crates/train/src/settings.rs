//! Reading run settings from partial files.
//!
//! A settings file names only what it changes; everything else keeps its
//! default, at any depth (the network configs inside a run included, whose
//! burn `Config` deserialisers have no defaults of their own). The file is
//! merged over the defaults' JSON form and the result deserialised, so a
//! key the defaults do not have is an error naming its path.

use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;

use crate::error::{Result, TrainError};

/// `T::default()` with the values of `partial` merged over it.
///
/// Objects merge key by key; any other value (numbers, strings, arrays,
/// `null`, an object where the default is not one) replaces the default
/// whole. Errors name the path of an unknown key or of a value that does
/// not fit.
pub fn from_partial<T: Default + Serialize + DeserializeOwned>(partial: Value) -> Result<T> {
    merged_over(&T::default(), partial)
}

/// `base` with the values of `partial` merged over it, by the rules of
/// [`from_partial`] (which merges over `T::default()`): e.g. a settings
/// file over `DenseFusionRun::cpu_tiny()`.
pub fn merged_over<T: Serialize + DeserializeOwned>(base: &T, partial: Value) -> Result<T> {
    let mut base = serde_json::to_value(base).map_err(|e| TrainError::Config {
        field: "settings".into(),
        reason: format!("the defaults do not serialise: {e}"),
    })?;
    merge(&mut base, partial, "")?;
    serde_path_to_error::deserialize(base).map_err(|e| {
        let field = e.path().to_string();
        TrainError::Config {
            field: if field == "." {
                "settings".into()
            } else {
                field
            },
            reason: e.into_inner().to_string(),
        }
    })
}

/// The tag of an internally tagged setting (`{"kind": "sgd", …}`).
const TAG: &str = "kind";

fn merge(base: &mut Value, over: Value, path: &str) -> Result<()> {
    match (base, over) {
        // Another variant of a tagged setting replaces the default's
        // fields rather than merging into them.
        (slot @ Value::Object(_), Value::Object(o))
            if o.get(TAG).is_some_and(|k| slot.get(TAG) != Some(k)) =>
        {
            *slot = Value::Object(o);
            Ok(())
        }
        (Value::Object(b), Value::Object(o)) => {
            for (key, value) in o {
                let here = if path.is_empty() {
                    key.clone()
                } else {
                    format!("{path}.{key}")
                };
                match b.get_mut(&key) {
                    Some(slot) => merge(slot, value, &here)?,
                    None => {
                        let known: Vec<&str> = b.keys().map(String::as_str).collect();
                        return Err(TrainError::Config {
                            field: here,
                            reason: format!("unknown setting; known here: {}", known.join(", ")),
                        });
                    }
                }
            }
            Ok(())
        }
        (slot, value) => {
            *slot = value;
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Default, PartialEq, Serialize, Deserialize)]
    struct Inner {
        a: u32,
        b: Option<u32>,
    }

    #[derive(Debug, Default, PartialEq, Serialize, Deserialize)]
    struct Outer {
        inner: Inner,
        list: Vec<u32>,
        name: String,
    }

    #[test]
    fn a_partial_file_merges_over_any_base() {
        let base = Outer {
            inner: Inner { a: 7, b: None },
            list: vec![9],
            name: "tiny".into(),
        };
        let v = merged_over(&base, serde_json::json!({"inner": {"b": 3}})).unwrap();
        assert_eq!(
            v,
            Outer {
                inner: Inner { a: 7, b: Some(3) },
                list: vec![9],
                name: "tiny".into()
            }
        );
        let e = merged_over(&base, serde_json::json!({"nme": "x"}))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nme"), "{e}");
    }

    #[test]
    fn nested_keys_merge_and_unknown_ones_are_named() {
        let v: Outer =
            from_partial(serde_json::json!({"inner": {"b": 3}, "list": [1, 2]})).unwrap();
        assert_eq!(
            v,
            Outer {
                inner: Inner { a: 0, b: Some(3) },
                list: vec![1, 2],
                name: String::new()
            }
        );
        let e = from_partial::<Outer>(serde_json::json!({"inner": {"c": 1}}))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("inner.c") && e.contains("known here: a, b"),
            "{e}"
        );
        // A value of the wrong type names its key.
        let e = from_partial::<Outer>(serde_json::json!({"name": 5}))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("config name: invalid type"), "{e}");
        let e = from_partial::<Outer>(serde_json::json!({"inner": {"b": "x"}}))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("config inner.b: invalid type"), "{e}");
    }
}
