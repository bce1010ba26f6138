//! Which mine level each gallery of the pose graph belongs to. Frames name their level,
//! but galleries, nodes and access points carry only heights, so the level of a gallery
//! is found from where the level's reference frames were: each placed frame votes for
//! the gallery of the node nearest to it in plan, and a gallery takes the level with
//! most votes. A gallery no frame drove (a ramp between levels) has none.

use super::SurveyData;
use crate::geometry::Pose2;
use std::collections::BTreeMap;

/// At most this many frames of a level vote (evenly spread), so the cost stays at a
/// few million distance checks on any survey.
const MAX_VOTERS: usize = 2000;

/// A frame further than this from every node (in plan, metres) does not vote: it lies
/// where the graph has no gallery.
const MAX_NODE_DISTANCE_M: f64 = 10.0;

/// The level of each gallery named by the pose graph's nodes; `None` where no frame was
/// near it. `world_from_vehicle` holds the survey's frames' placed poses (as
/// `ReferencePoses` does); frames without one do not vote.
pub fn gallery_levels(
    survey: &SurveyData,
    world_from_vehicle: &[Option<Pose2>],
) -> BTreeMap<String, Option<String>> {
    let mut levels: BTreeMap<String, Option<String>> = BTreeMap::new();
    let Some(graph) = &survey.graph else {
        return levels;
    };
    for node in &graph.nodes {
        if let Some(gallery) = &node.gallery {
            levels.insert(gallery.clone(), None);
        }
    }
    let mut by_level: BTreeMap<&Option<String>, Vec<Pose2>> = BTreeMap::new();
    for (frame, pose) in survey.frames.iter().zip(world_from_vehicle) {
        if let Some(pose) = pose {
            by_level.entry(&frame.level).or_default().push(*pose);
        }
    }
    // votes[gallery][level]
    let mut votes: BTreeMap<&str, BTreeMap<&Option<String>, usize>> = BTreeMap::new();
    for (level, poses) in &by_level {
        let step = poses.len().div_ceil(MAX_VOTERS).max(1);
        for pose in poses.iter().step_by(step) {
            let nearest = graph
                .nodes
                .iter()
                .filter_map(|n| Some((n.gallery.as_deref()?, n)))
                .map(|(g, n)| (g, (n.position[0] - pose.x).hypot(n.position[1] - pose.y)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((gallery, d)) = nearest
                && d <= MAX_NODE_DISTANCE_M
            {
                *votes.entry(gallery).or_default().entry(level).or_default() += 1;
            }
        }
    }
    for (gallery, counts) in votes {
        let best = counts
            .into_iter()
            .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(a.0)))
            .map(|(level, _)| level.clone());
        if let (Some(slot), Some(level)) = (levels.get_mut(gallery), best) {
            *slot = level;
        }
    }
    levels
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::survey::{Frame, Node, PoseGraph, Role};

    fn frame(level: &str) -> Frame {
        Frame {
            frame_id: String::new(),
            time_s: 0.0,
            camera: 0,
            image: String::new(),
            role: Role::Reference,
            level: Some(level.into()),
            odom: None,
            surveyed: None,
            coarse: None,
            coarse_sigma: None,
            gt: None,
        }
    }

    fn node(id: &str, x: f64, y: f64, gallery: &str) -> Node {
        Node {
            node_id: id.into(),
            position: [x, y, 1.5],
            gallery: Some(gallery.into()),
        }
    }

    #[test]
    fn each_gallery_takes_the_level_driven_through_it() {
        // An upper drift along y = 0, a lower one along y = 30 that passes under the
        // upper drift's east end, and a ramp no frame drove.
        let mut survey = SurveyData {
            graph: Some(PoseGraph {
                nodes: vec![
                    node("u0", 0.0, 0.0, "upper"),
                    node("u1", 20.0, 0.0, "upper"),
                    node("l0", 20.0, 30.0, "lower"),
                    node("l1", 20.0, 2.0, "lower"),
                    node("r0", 50.0, 50.0, "ramp"),
                ],
                edges: vec![],
            }),
            ..SurveyData::default()
        };
        let mut poses = Vec::new();
        for i in 0..20 {
            survey.frames.push(frame("L1"));
            poses.push(Some(Pose2::new(i as f64, 0.1, 0.0)));
            survey.frames.push(frame("L2"));
            poses.push(Some(Pose2::new(20.0, 30.0 - i as f64 * 1.5, 0.0)));
        }
        // An unplaced frame and one far from every node vote for nothing.
        survey.frames.push(frame("L3"));
        poses.push(None);
        survey.frames.push(frame("L3"));
        poses.push(Some(Pose2::new(500.0, 500.0, 0.0)));
        let levels = gallery_levels(&survey, &poses);
        assert_eq!(levels["upper"].as_deref(), Some("L1"));
        assert_eq!(levels["lower"].as_deref(), Some("L2"));
        assert_eq!(levels["ramp"], None);
        assert_eq!(levels.len(), 3);
    }
}
