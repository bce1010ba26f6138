//! The Wi-Fi tab: the scans, the selected scan's node likelihoods and the access
//! points heard.

use super::super::{Studio, style};

pub(super) fn wifi_tab_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    let before = studio.scan;
    scans_ui(studio, ui);
    if studio.scan != before {
        studio.show_scan(studio.scan);
    }
}

fn scans_ui(studio: &mut Studio, ui: &mut egui::Ui) {
    let Some(survey) = studio.survey.clone() else {
        ui.label("No survey open.");
        return;
    };
    let Some(report) = &studio.rssi else {
        if survey.graph.is_none() {
            ui.label(
                "This survey has no pose graph (nodes.csv or graph.g2o): no Wi-Fi localisation.",
            );
        } else {
            ui.label("Computing likelihoods…");
        }
        return;
    };
    let s = &report.summary;
    ui.label(s.describe());
    if report.scans.is_empty() {
        return;
    }
    let last = report.scans.len() - 1;
    let mut scan = studio.scan.min(last);
    let time = report.scans[scan].likelihood.time_s;
    ui.add(egui::Slider::new(&mut scan, 0..=last).text(format!("scan (t = {time:.1} s)")));
    if scan != studio.scan {
        studio.scan = scan;
        studio.overlays.graph = true;
    }
    let Some(r) = report.scans.get(studio.scan) else {
        return;
    };
    let l = &r.likelihood;
    let graph = survey.graph.as_ref();
    let node_name = |i: Option<usize>| {
        i.and_then(|i| graph?.nodes.get(i))
            .map(|n| n.node_id.clone())
            .unwrap_or_else(|| "–".into())
    };
    match &l.failure {
        Some(f) => {
            ui.colored_label(style::ERROR, format!("localisation failed: {f}"));
        }
        None => {
            ui.label(format!(
                "best node {} ({} candidates of {}), truth nearest {}{}",
                node_name(l.best_node),
                l.candidates,
                l.log_likelihood.len(),
                node_name(r.gt_node),
                r.error_m
                    .map(|e| format!(", error {e:.2} m"))
                    .unwrap_or_default()
            ));
        }
    }
    ui.label("Heard access points (observed against modelled at the best node):");
    let scene_model = timtam_core::wifi::WifiModel::new(
        &studio.project.editable.params.wifi,
        &survey.access_points,
    );
    egui::Grid::new("heard").striped(true).show(ui, |ui| {
        ui.strong("BSSID");
        ui.strong("observed");
        ui.strong("modelled");
        ui.end_row();
        if let Some(scan) = survey.scans.get(studio.scan) {
            for reading in &scan.readings {
                let ap = survey
                    .access_points
                    .iter()
                    .find(|a| a.bssid == reading.bssid);
                let modelled = match (ap, l.best_node.and_then(|b| graph?.nodes.get(b))) {
                    (Some(ap), Some(node)) => {
                        let d = timtam_core::wifi::dist3(node.position, ap.position);
                        format!("{:.1} dBm", scene_model.for_ap(&ap.bssid).rssi_at(d))
                    }
                    (Some(_), None) => "–".into(),
                    (None, _) => "unknown AP".into(),
                };
                let strongest = l.strongest_ap.as_deref() == Some(reading.bssid.as_str());
                ui.label(if strongest {
                    format!("{} (strongest)", reading.bssid)
                } else {
                    reading.bssid.clone()
                });
                ui.label(format!("{:.1} dBm", reading.rssi_dbm));
                ui.label(modelled);
                ui.end_row();
            }
        }
    });
    if !s.unknown_bssids.is_empty() {
        ui.label("Unknown access points in this survey (readings):");
        for (b, n) in &s.unknown_bssids {
            ui.label(format!("  {b}: {n}"));
        }
    }
    let failures: Vec<f64> = report
        .scans
        .iter()
        .filter(|s| !s.likelihood.available())
        .map(|s| s.likelihood.time_s)
        .collect();
    if !failures.is_empty() {
        ui.colored_label(
            style::ATTENTION,
            format!(
                "{} scans failed (t = {:.0}–{:.0} s among them)",
                failures.len(),
                failures.first().copied().unwrap_or(0.0),
                failures.last().copied().unwrap_or(0.0)
            ),
        );
    }
}
