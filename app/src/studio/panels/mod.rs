//! The studio's panels and windows around the canvas, one module each: [`menu`] (menus,
//! tools, jobs, status bar), the side panel's tabs ([`layers`] with [`curation`],
//! [`params`], [`runs`],
//! [`wifi`]), the [`timeline`], the [`inspector`], the [`import_bag`] dialog, the
//! [`map_runs`] window and the other [`windows`]. Each reads
//! the studio's state and turns clicks into plain changes of it.

mod curation;
mod import_bag;
mod inspector;
mod layers;
mod map_runs;
mod marks;
mod menu;
mod params;
mod plan;
mod runs;
mod timeline;
mod wifi;
mod windows;

pub use import_bag::import_bag_window_ui;
pub use inspector::{InspectorPanel, inspector_window_ui};
pub use map_runs::map_runs_window_ui;
pub use menu::{status_bar_ui, top_bar_ui};
pub use params::ParamsEditor;
pub use runs::{ResultsFilter, SortKey};
pub use timeline::{Timeline, timeline_ui};
pub use windows::{messages_window_ui, problems_window_ui, toasts_ui};

use super::{Studio, Tab};

pub fn side_panel_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    egui::Panel::right("side_panel")
        .resizable(true)
        .default_size(380.0)
        .show(ui, |ui| {
            ui.horizontal(|ui| {
                for tab in Tab::ALL {
                    if ui
                        .selectable_label(studio.tab == tab, tab.label())
                        .clicked()
                    {
                        studio.tab = tab;
                    }
                }
            });
            ui.separator();
            egui::ScrollArea::vertical()
                .auto_shrink([false, false])
                .show(ui, |ui| match studio.tab {
                    Tab::Layers => layers::layers_tab_ui(studio, ui),
                    Tab::Parameters => params::params_tab_ui(studio, ui),
                    Tab::Runs => runs::runs_tab_ui(studio, ui),
                    Tab::WiFi => wifi::wifi_tab_ui(studio, ui),
                });
        });
}
