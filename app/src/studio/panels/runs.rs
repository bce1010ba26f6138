//! The Runs tab: refinement runs, the results table sorted and filtered, and the
//! run's plots (error CDFs, confidence against error).

use super::super::jobs::JobKind;
use super::super::{Selection, Studio, style};
use egui_extras::{Column, TableBuilder};

/// How the results table is sorted and filtered.
#[derive(Clone, Debug, PartialEq)]
pub struct ResultsFilter {
    pub sort: SortKey,
    pub descending: bool,
    pub min_confidence: f64,
    pub applied: Option<bool>,
    pub only_unreviewed: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SortKey {
    Frame,
    Confidence,
    Error,
    Verdict,
}

impl Default for ResultsFilter {
    fn default() -> Self {
        Self {
            sort: SortKey::Frame,
            descending: false,
            min_confidence: 0.0,
            applied: None,
            only_unreviewed: false,
        }
    }
}

pub(super) fn runs_tab_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    ui.horizontal(|ui| {
        let ready = studio.refine_map.is_some() && !studio.jobs.is_running(JobKind::Refine);
        if ui
            .add_enabled(ready, egui::Button::new("Refine queries"))
            .clicked()
        {
            studio.start_refine();
        }
        let can_calibrate = studio.refine_map.is_some()
            && studio.poses.is_some()
            && !studio.jobs.is_running(JobKind::Calibrate);
        if ui
            .add_enabled(can_calibrate, egui::Button::new("Calibrate gate"))
            .on_hover_text(
                "Hold reference frames out of the mosaic, refine them from perturbed poses and fit the confidence model to this ceiling",
            )
            .clicked()
        {
            studio.start_calibrate();
        }
        if !studio.project.runs.is_empty() {
            let current = studio.current_run.unwrap_or(0);
            let name = studio
                .project
                .runs
                .get(current)
                .map(|r| r.name.clone())
                .unwrap_or_default();
            egui::ComboBox::from_label("Run")
                .selected_text(name)
                .show_ui(ui, |ui| {
                    for (i, r) in studio.project.runs.iter().enumerate() {
                        ui.selectable_value(&mut studio.current_run, Some(i), &r.name);
                    }
                });
        }
    });
    gate_ui(studio, ui);
    let Some(run_index) = studio
        .current_run
        .filter(|i| *i < studio.project.runs.len())
    else {
        ui.label("No run yet: build the mosaic, then Refine queries.");
        return;
    };
    let run = &studio.project.runs[run_index];
    let applied = run.results.iter().filter(|r| r.applied).count();
    ui.label(format!(
        "{} queries, {applied} applied, {} skipped, threshold {:.2}",
        run.results.len(),
        run.skipped.len(),
        run.params.refine.threshold
    ));
    evaluation_ui(ui, &run.results);
    ui.horizontal(|ui| {
        ui.label("Show");
        let f = &mut studio.filter;
        ui.selectable_value(&mut f.applied, None, "all");
        ui.selectable_value(&mut f.applied, Some(true), "applied");
        ui.selectable_value(&mut f.applied, Some(false), "not applied");
        ui.checkbox(&mut f.only_unreviewed, "unreviewed");
    });
    ui.add(egui::Slider::new(&mut studio.filter.min_confidence, 0.0..=1.0).text("min confidence"));
    let verdicts = studio
        .project
        .editable
        .verdicts
        .get(&run_index)
        .cloned()
        .unwrap_or_default();
    let mut rows: Vec<usize> = (0..run.results.len())
        .filter(|&i| {
            let r = &run.results[i];
            studio.filter.applied.is_none_or(|a| r.applied == a)
                && r.confidence >= studio.filter.min_confidence
                && (!studio.filter.only_unreviewed || !verdicts.contains_key(&r.frame_id))
        })
        .collect();
    let key = |i: &usize| -> (f64, String) {
        let r = &run.results[*i];
        match studio.filter.sort {
            SortKey::Frame => (0.0, r.frame_id.clone()),
            SortKey::Confidence => (r.confidence, String::new()),
            SortKey::Error => (r.error_m().unwrap_or(f64::INFINITY), String::new()),
            SortKey::Verdict => (
                verdicts
                    .get(&r.frame_id)
                    .map(|v| v.kind as usize as f64)
                    .unwrap_or(-1.0),
                String::new(),
            ),
        }
    };
    rows.sort_by(|a, b| {
        let (ka, kb) = (key(a), key(b));
        ka.0.total_cmp(&kb.0).then(ka.1.cmp(&kb.1))
    });
    if studio.filter.descending {
        rows.reverse();
    }
    let mut clicked_row = None;
    let mut sort_clicked = None;
    let selected_index = match &studio.selection {
        Some(Selection::Result { run, index }) if *run == run_index => Some(*index),
        _ => None,
    };
    TableBuilder::new(ui)
        .id_salt("results")
        .striped(true)
        .column(Column::auto().at_least(70.0))
        .column(Column::auto())
        .column(Column::auto())
        .column(Column::auto())
        .column(Column::remainder())
        .max_scroll_height(260.0)
        .header(20.0, |mut header| {
            for (label, key) in [
                ("Frame", Some(SortKey::Frame)),
                ("Applied", None),
                ("Confidence", Some(SortKey::Confidence)),
                ("Error m", Some(SortKey::Error)),
                ("Verdict", Some(SortKey::Verdict)),
            ] {
                header.col(|ui| match key {
                    Some(k) => {
                        let arrow = if studio.filter.sort == k {
                            if studio.filter.descending {
                                " (desc)"
                            } else {
                                " (asc)"
                            }
                        } else {
                            ""
                        };
                        if ui.button(format!("{label}{arrow}")).clicked() {
                            sort_clicked = Some(k);
                        }
                    }
                    None => {
                        ui.strong(label);
                    }
                });
            }
        })
        .body(|mut body| {
            for &i in &rows {
                let r = &run.results[i];
                body.row(18.0, |mut row| {
                    row.set_selected(selected_index == Some(i));
                    row.col(|ui| {
                        if ui
                            .selectable_label(selected_index == Some(i), &r.frame_id)
                            .clicked()
                        {
                            clicked_row = Some(i);
                        }
                    });
                    row.col(|ui| {
                        ui.label(if r.applied { "yes" } else { "no" });
                    });
                    row.col(|ui| {
                        ui.label(format!("{:.3}", r.confidence));
                    });
                    row.col(|ui| {
                        ui.label(r.error_m().map(|e| format!("{e:.3}")).unwrap_or("–".into()));
                    });
                    row.col(|ui| {
                        ui.label(
                            verdicts
                                .get(&r.frame_id)
                                .map(|v| v.kind.label())
                                .unwrap_or(""),
                        );
                    });
                });
            }
        });
    if let Some(k) = sort_clicked {
        if studio.filter.sort == k {
            studio.filter.descending = !studio.filter.descending;
        } else {
            studio.filter.sort = k;
            studio.filter.descending = false;
        }
    }
    if let Some(i) = clicked_row {
        studio.select_and_show(Selection::Result {
            run: run_index,
            index: i,
        });
        studio.start_inspect(run_index, i);
    }
    ui.separator();
    run_plots_ui(studio, ui, run_index);
}

/// A plot's x axis with its label, and tick labels as dense as a side panel allows
/// (egui_plot's defaults leave two or three on a plot this narrow).
fn x_axis(label: &str) -> egui_plot::AxisHints<'static> {
    egui_plot::AxisHints::new_x()
        .label(label.to_string())
        .label_spacing(28.0..=44.0)
}

fn y_axis(label: &str) -> egui_plot::AxisHints<'static> {
    egui_plot::AxisHints::new_y()
        .label(label.to_string())
        .label_spacing(14.0..=22.0)
}

pub(super) fn run_plots_ui(studio: &Studio, ui: &mut egui::Ui, run_index: usize) {
    use egui_plot::{Legend, Line, Plot, PlotPoints, Points, VLine};
    let Some(run) = studio.project.runs.get(run_index) else {
        return;
    };
    let mut coarse: Vec<f64> = run
        .results
        .iter()
        .filter_map(|r| r.coarse_error_m())
        .collect();
    let mut fin: Vec<f64> = run.results.iter().filter_map(|r| r.error_m()).collect();
    if coarse.is_empty() {
        ui.label("No ground truth in this survey: no error plots.");
        return;
    }
    coarse.sort_by(f64::total_cmp);
    fin.sort_by(f64::total_cmp);
    let cdf = |v: &[f64]| -> PlotPoints<'static> {
        let n = v.len() as f64;
        v.iter()
            .enumerate()
            .map(|(i, e)| [*e, (i + 1) as f64 / n])
            .collect()
    };
    ui.label("Error CDF (m)");
    Plot::new("error_cdf")
        .height(150.0)
        .legend(Legend::default())
        .custom_x_axes(vec![x_axis("error (m)")])
        .custom_y_axes(vec![y_axis("fraction of queries")])
        .show(ui, |p| {
            p.line(
                Line::new("coarse", cdf(&coarse))
                    .color(style::COARSE)
                    .allow_band(false),
            );
            p.line(
                Line::new("final", cdf(&fin))
                    .color(style::APPLIED)
                    .allow_band(false),
            );
        });
    ui.label("Confidence against refined error");
    let pts: PlotPoints = run
        .results
        .iter()
        .filter_map(|r| Some([r.refined_error_m()?, r.confidence]))
        .collect();
    let threshold = run.params.refine.threshold;
    Plot::new("confidence")
        .height(150.0)
        .custom_x_axes(vec![x_axis("refined error (m)")])
        .custom_y_axes(vec![y_axis("confidence")])
        .show(ui, |p| {
            p.points(
                Points::new("queries", pts)
                    .radius(3.0)
                    .color(style::PLOT_POINTS),
            );
            p.hline(egui_plot::HLine::new("threshold", threshold).color(style::THRESHOLD));
            p.vline(VLine::new("10 cm", 0.10).color(style::REFERENCE_LINE));
        });
    reliability_plot_ui(ui, run);
}

/// Each bin of confidence against the share of its queries whose best fit is within
/// 10 cm: a calibrated confidence follows the diagonal.
fn reliability_plot_ui(ui: &mut egui::Ui, run: &crate::studio::project::Run) {
    let bins = timtam_core::pipeline::evaluate_results(&run.results).reliability;
    if bins.is_empty() {
        return;
    }
    ui.label(format!(
        "Reliability of the {} confidence (observed share within 10 cm)",
        run.params.refine.confidence.name()
    ));
    reliability_bins_ui(ui, "reliability", &bins);
}

/// A reliability diagram: the bins' observed share against their mean confidence,
/// with the diagonal.
fn reliability_bins_ui(
    ui: &mut egui::Ui,
    id: &str,
    bins: &[timtam_core::evaluate::ReliabilityBin],
) {
    use egui_plot::{Legend, Line, Plot, PlotPoints, Points};
    let observed: PlotPoints = bins.iter().map(|b| [b.predicted, b.observed]).collect();
    Plot::new(id)
        .height(150.0)
        .legend(Legend::default())
        .custom_x_axes(vec![x_axis("confidence")])
        .custom_y_axes(vec![y_axis("share within 10 cm")])
        .include_x(0.0)
        .include_x(1.0)
        .include_y(0.0)
        .include_y(1.0)
        .show(ui, |p| {
            p.line(
                Line::new("calibrated", vec![[0.0, 0.0], [1.0, 1.0]])
                    .color(style::REFERENCE_LINE)
                    .allow_band(false),
            );
            p.line(
                Line::new(
                    "bins",
                    bins.iter()
                        .map(|b| [b.predicted, b.observed])
                        .collect::<PlotPoints>(),
                )
                .color(style::APPLIED)
                .allow_band(false),
            );
            p.points(
                Points::new("bins", observed)
                    .radius(4.0)
                    .color(style::APPLIED),
            );
        });
}

/// Which gate the refinements use: the confidence and threshold, and the map's own
/// calibration where it has one, with what it found on the held-out frames and its
/// reliability diagram.
fn gate_ui(studio: &Studio, ui: &mut egui::Ui) {
    use timtam_core::gate::GateSource;
    let refine = &studio.project.editable.params.refine;
    let in_use = studio.refine_map.as_ref().and_then(|m| m.gate.as_ref());
    let heading = match (refine.confidence, in_use.map(|g| g.source)) {
        (timtam_core::params::ConfidenceKind::Ratio, _) => {
            format!("Gate: ratio confidence ≥ {:.2}", refine.threshold)
        }
        (_, Some(GateSource::Fitted)) => format!(
            "Gate: calibrated ≥ {:.2}, the map's own model",
            refine.threshold
        ),
        (_, Some(GateSource::Shipped)) => format!(
            "Gate: calibrated ≥ {:.2}, the shipped model, checked on this map",
            refine.threshold
        ),
        (_, None) => format!(
            "Gate: calibrated ≥ {:.2}, the shipped model (not calibrated on this map)",
            refine.threshold
        ),
    };
    let Some(gate) = studio.project.gate.as_ref() else {
        ui.label(heading);
        return;
    };
    egui::CollapsingHeader::new(heading)
        .id_salt("gate")
        .show(ui, |ui| {
            if in_use.is_none() {
                ui.colored_label(
                    style::THRESHOLD,
                    "The calibration below was made with other parameters (score, resolution or footprint): calibrate again to use it.",
                );
            }
            for line in gate.summary() {
                ui.label(line);
            }
            if !gate.reliability.is_empty() {
                reliability_bins_ui(ui, "gate_reliability", &gate.reliability);
            }
        });
}

/// The run against ground truth, as `timtam eval` reports it (the core's summary of
/// spec §4.5), where the survey has ground truth.
fn evaluation_ui(ui: &mut egui::Ui, results: &[timtam_core::pipeline::QueryResult]) {
    let s = timtam_core::pipeline::evaluate_results(results);
    if s.queries == 0 {
        return;
    }
    ui.label(format!(
        "Against ground truth ({} queries): {}",
        s.queries,
        s.describe()
    ));
}
