//! The bundled sample survey loads cleanly and has what every tool expects.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use timtam_core::{Role, Survey};

#[test]
fn sample_survey_loads_with_no_warnings() {
    let survey = Survey::load(&timtam_tests::sample_survey()).expect("sample loads");
    assert!(
        survey.warnings.is_empty(),
        "warnings: {:?}",
        survey.warnings
    );
    assert!(survey.skipped.is_empty(), "skipped: {:?}", survey.skipped);
    let refs = survey
        .frames
        .iter()
        .filter(|f| f.role == Role::Reference)
        .count();
    let queries = survey
        .frames
        .iter()
        .filter(|f| f.role == Role::Query)
        .count();
    assert!(
        refs >= 80 && queries >= 10,
        "{refs} references, {queries} queries"
    );
    assert_eq!(survey.levels().len(), 2, "two mine levels");
    let anchors = survey.all_anchors();
    assert!(anchors.len() >= 4);
    assert!(
        anchors.iter().any(|a| a.pose.theta.is_none()),
        "some anchors are heading-free"
    );
    assert!(
        survey
            .frames
            .iter()
            .filter(|f| f.role == Role::Query)
            .all(|f| f.coarse.is_some() && f.gt.is_some())
    );
    assert!(
        !survey.access_points.is_empty()
            && !survey.galleries.is_empty()
            && !survey.scans.is_empty()
    );
    let graph = survey.graph.as_ref().expect("pose graph");
    assert!(graph.nodes.len() > 20 && graph.edges.len() >= graph.nodes.len() - 1);
}

#[test]
fn sample_survey_stays_small() {
    let bytes: usize = timtam_tests::tree_bytes(&timtam_tests::sample_survey())
        .iter()
        .map(|(_, b)| b.len())
        .sum();
    assert!(bytes < 8 * 1024 * 1024, "sample survey is {bytes} bytes");
}
