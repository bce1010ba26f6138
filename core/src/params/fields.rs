//! The parameters as a form's text fields: every scalar parameter by its key path
//! (`mosaic.l_patch`) as text, named values with the names they take, and the
//! parameters read back from edited fields with every wrong field named at once (the
//! studio's parameters panel).

use super::{FieldError, Params};

/// One scalar parameter as text, for a form: its key path (`mosaic.l_patch`), its text,
/// and for a named value the names it takes.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamField {
    pub key: String,
    pub text: String,
    pub choices: Option<&'static [&'static str]>,
}

/// The names a switch (`relief.estimate`) takes.
pub const SWITCH: &[&str] = &["true", "false"];

impl Params {
    /// Every scalar parameter as `(key path, text)`, by section and key: numbers as JSON
    /// writes them, named values by their names, switches as `true` or `false`. Per-AP
    /// models are left out.
    pub fn fields(&self) -> Vec<ParamField> {
        let mut fields = Vec::new();
        let Ok(serde_json::Value::Object(sections)) = serde_json::to_value(self) else {
            return fields;
        };
        for (section, values) in sections {
            let serde_json::Value::Object(values) = values else {
                continue;
            };
            for (key, value) in values {
                let path = format!("{section}.{key}");
                match value {
                    serde_json::Value::String(text) => fields.push(ParamField {
                        choices: Self::choices(&path),
                        key: path,
                        text,
                    }),
                    serde_json::Value::Number(n) => fields.push(ParamField {
                        key: path,
                        text: n.to_string(),
                        choices: None,
                    }),
                    serde_json::Value::Bool(on) => fields.push(ParamField {
                        key: path,
                        text: on.to_string(),
                        choices: Some(SWITCH),
                    }),
                    _ => {}
                }
            }
        }
        fields
    }

    /// The names a named parameter takes (`refine.score`), or None for a number.
    pub fn choices(key: &str) -> Option<&'static [&'static str]> {
        match key {
            "refine.score" => Some(&["paper_sad", "zncc"]),
            "refine.confidence" => Some(&["ratio", "calibrated"]),
            "grid.model" => Some(&["similarity", "rigid"]),
            _ => None,
        }
    }

    /// `self` with the fields' texts parsed in (a named field as its name, every other
    /// as a number) and validated. Every field that is wrong is reported, each with
    /// its key path.
    pub fn with_fields(&self, fields: &[ParamField]) -> Result<Params, Vec<FieldError>> {
        let mut doc = match serde_json::to_value(self) {
            Ok(doc) => doc,
            Err(e) => {
                return Err(vec![FieldError {
                    key: String::new(),
                    message: e.to_string(),
                }]);
            }
        };
        let mut errors = Vec::new();
        for field in fields {
            let Some((section, key)) = field.key.split_once('.') else {
                continue;
            };
            let text = field.text.trim();
            let value = match field.choices {
                Some(names) if names == SWITCH && names.contains(&text) => {
                    serde_json::Value::Bool(text == "true")
                }
                Some(names) if names.contains(&text) => serde_json::Value::String(text.into()),
                Some(names) => {
                    errors.push(FieldError {
                        key: field.key.clone(),
                        message: format!("`{text}` is not one of {}", names.join(", ")),
                    });
                    continue;
                }
                None => match serde_json::from_str::<serde_json::Value>(text) {
                    Ok(v @ serde_json::Value::Number(_)) => v,
                    _ => {
                        errors.push(FieldError {
                            key: field.key.clone(),
                            message: format!("`{text}` is not a number"),
                        });
                        continue;
                    }
                },
            };
            doc[section][key] = value;
        }
        let mut params: Params = match serde_json::from_value(doc) {
            Ok(p) => p,
            Err(e) => {
                errors.push(FieldError {
                    key: String::new(),
                    message: e.to_string(),
                });
                return Err(errors);
            }
        };
        // A confidence changed with its threshold left as it was takes the new one's.
        if params.refine.confidence != self.refine.confidence
            && params.refine.threshold == self.refine.threshold
            && self.refine.threshold == self.refine.confidence.default_threshold()
        {
            params.refine.threshold = params.refine.confidence.default_threshold();
        }
        let range: Vec<FieldError> = params
            .range_errors()
            .into_iter()
            .filter(|e| !errors.iter().any(|f| f.key == e.key))
            .collect();
        errors.extend(range);
        if errors.is_empty() {
            Ok(params)
        } else {
            Err(errors)
        }
    }
}
