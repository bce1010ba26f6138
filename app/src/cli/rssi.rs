//! `timtam rssi` and `timtam rssi-fit`: Wi-Fi likelihoods of every scan, and the
//! path-loss model fitted to scans with known positions.

use super::{load_params, load_survey, write_json};
use anyhow::{Context, Result};

pub fn rssi(
    survey_path: &std::path::Path,
    json: &std::path::Path,
    params: Option<&std::path::Path>,
) -> Result<()> {
    let params = load_params(params)?;
    let survey = load_survey(survey_path)?;
    let report = timtam_core::wifi::localise_survey(&survey, &params.wifi)
        .with_context(|| format!("localising the scans of {}", survey_path.display()))?;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    let graph = survey
        .graph
        .as_ref()
        .ok_or(timtam_core::wifi::WifiError::NoGraph)?;
    let mut doc = timtam_core::wifi::report_json(&report, graph, &params.wifi);
    if let Some(obj) = doc.as_object_mut() {
        obj.insert("survey".into(), survey_path.display().to_string().into());
    }
    write_json(json, &doc)?;
    let s = &report.summary;
    eprintln!(
        "wrote {}: {}, {} readings of {} unknown BSSIDs",
        json.display(),
        s.describe(),
        s.unknown_readings,
        s.unknown_bssids.len()
    );
    Ok(())
}

pub fn rssi_fit(
    survey_path: &std::path::Path,
    out: Option<&std::path::Path>,
    json: Option<&std::path::Path>,
    params: Option<&std::path::Path>,
) -> Result<()> {
    let mut params = load_params(params)?;
    let survey = load_survey(survey_path)?;
    let fit = timtam_core::wifi::fit_path_loss(&survey.access_points, &survey.scans)
        .with_context(|| format!("fitting the path-loss model of {}", survey_path.display()))?;
    let g = &fit.global;
    println!(
        "global: rssi_d0_dbm {:.2}  eta {:.3}  sigma_db {:.2}  ({} readings from {} positioned scans; {} unknown-AP readings left out)",
        g.rssi_d0_dbm, g.eta, g.sigma_db, g.readings, fit.scans_used, fit.unknown_readings
    );
    println!("bssid              readings  rssi_d0_dbm    eta  sigma_db");
    for a in &fit.per_ap {
        println!(
            "{:<18} {:>8}  {:>11.2} {:>6.3} {:>9.2}{}",
            a.bssid,
            a.readings,
            a.rssi_d0_dbm,
            a.eta,
            a.sigma_db,
            if a.fitted {
                ""
            } else {
                "  (global: too few readings or distances)"
            }
        );
    }
    params.wifi = fit.to_params();
    if let Some(out) = out {
        write_json(out, &serde_json::to_value(&params)?)?;
        eprintln!("wrote {} (use it with --params)", out.display());
    }
    if let Some(json) = json {
        write_json(
            json,
            &serde_json::json!({
                "format": "timtam-rssi-fit/1",
                "survey": survey_path.display().to_string(),
                "fit": fit,
            }),
        )?;
        eprintln!("wrote {}", json.display());
    }
    Ok(())
}
