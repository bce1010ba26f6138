//! The Parameters tab: every tunable of PARAMS.json as a form field, checked as it is
//! typed (every wrong field at once), named values and switches (`relief.estimate`) as choices.

use super::super::Studio;
use super::super::project::EditKind;
use super::super::style;
use timtam_core::params::{FieldError, ParamField, Params};

/// The parameters panel's fields and what is wrong with them as typed.
#[derive(Clone, Debug, Default)]
pub struct ParamsEditor {
    /// Every scalar parameter, by key path (`mosaic.l_patch`).
    pub fields: Vec<ParamField>,
    /// Every field that is wrong as typed, each naming its key.
    pub errors: Vec<FieldError>,
}

impl ParamsEditor {
    /// The error of one field, if it has one.
    pub fn error_of(&self, key: &str) -> Option<&FieldError> {
        self.errors.iter().find(|e| e.key == key)
    }
}

impl Studio {
    /// The form's fields back to the project's parameters.
    pub fn reset_params_editor(&mut self) {
        self.params_editor = params_fields(&self.project.editable.params);
    }
}

/// The parameters as form fields.
pub fn params_fields(params: &Params) -> ParamsEditor {
    ParamsEditor {
        fields: params.fields(),
        errors: Vec::new(),
    }
}

pub(super) fn params_tab_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    ui.heading("Parameters");
    ui.label("Every tunable of PARAMS.json; checked as you type.");
    let mut changed = false;
    let editor = &mut studio.params_editor;
    let errors = editor.errors.clone();
    // The fields scroll; the errors and the buttons below them stay in view.
    let below = 60.0 + 20.0 * errors.len().min(4) as f32;
    egui::ScrollArea::vertical()
        .max_height((ui.available_height() - below).max(120.0))
        .auto_shrink([false, true])
        .show(ui, |ui| {
            egui::Grid::new("params")
                .striped(true)
                .num_columns(2)
                .show(ui, |ui| {
                    for field in editor.fields.iter_mut() {
                        let wrong = errors.iter().any(|e| e.key == field.key);
                        let text = egui::RichText::new(field.key.as_str());
                        let label = ui.label(if wrong {
                            text.color(style::ERROR)
                        } else {
                            text
                        });
                        match field.choices {
                            Some(names) => {
                                egui::ComboBox::from_id_salt(field.key.as_str())
                                    .selected_text(field.text.as_str())
                                    .show_ui(ui, |ui| {
                                        for name in names {
                                            if ui
                                                .selectable_label(field.text == *name, *name)
                                                .clicked()
                                            {
                                                field.text = (*name).to_string();
                                                changed = true;
                                            }
                                        }
                                    })
                                    .response
                                    .labelled_by(label.id);
                            }
                            None => {
                                let edit = egui::TextEdit::singleline(&mut field.text)
                                    .desired_width(120.0);
                                if ui.add(edit).labelled_by(label.id).changed() {
                                    changed = true;
                                }
                            }
                        }
                        ui.end_row();
                    }
                });
        });
    let parsed = studio
        .project
        .editable
        .params
        .with_fields(&studio.params_editor.fields);
    if changed || !studio.params_editor.errors.is_empty() {
        studio.params_editor.errors = parsed.as_ref().err().cloned().unwrap_or_default();
    }
    for e in &studio.params_editor.errors {
        ui.colored_label(style::ERROR, e.to_string());
    }
    ui.horizontal(|ui| {
        let ok = parsed
            .as_ref()
            .ok()
            .filter(|p| **p != studio.project.editable.params)
            .cloned();
        if ui
            .add_enabled(ok.is_some(), egui::Button::new("Apply"))
            .clicked()
            && let Some(p) = ok
        {
            studio.edit(EditKind::Params, "Change parameters", |e| e.params = p);
        }
        if ui.button("Reset fields").clicked() {
            studio.reset_params_editor();
        }
        if ui.button("Defaults").clicked() {
            studio.params_editor = params_fields(&Params::default());
        }
    });
}
