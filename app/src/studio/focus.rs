//! Levels as the studio's filter: where each selectable item is (its level and its
//! place on the map), selecting an item so the canvas shows its level and centres on
//! it, and the check that keeps a tool from placing one level's item on another.

use super::{Selection, Studio};

/// Where an item is: its level (`None`: belongs to no level, like a ramp, or the
/// survey has one level) and its place on the map, world metres.
#[derive(Clone, Debug, PartialEq)]
pub struct Place {
    pub level: Option<Option<String>>,
    pub at_in_world: Option<[f64; 2]>,
}

impl Studio {
    /// The index of `level` among the shown map's levels.
    pub fn level_index(&self, level: &Option<String>) -> Option<usize> {
        self.shown_levels().iter().position(|l| l.level == *level)
    }

    /// The level of survey frame `i`.
    fn frame_level(&self, i: usize) -> Option<Option<String>> {
        Some(self.survey.as_ref()?.frames.get(i)?.level.clone())
    }

    /// The level of the frame named `frame_id`.
    pub fn level_of_frame_id(&self, frame_id: &str) -> Option<Option<String>> {
        let survey = self.survey.as_ref()?;
        let frame = survey.frames.iter().find(|f| f.frame_id == frame_id)?;
        Some(frame.level.clone())
    }

    /// The level of a pose-graph gallery, where the solved frames tell it.
    pub fn gallery_level(&self, gallery: Option<&str>) -> Option<&Option<String>> {
        self.gallery_levels.get(gallery?).filter(|l| l.is_some())
    }

    /// Where the selected item is.
    pub fn place_of(&self, selection: &Selection) -> Place {
        let survey = self.survey.as_deref();
        let none = Place {
            level: None,
            at_in_world: None,
        };
        match selection {
            Selection::Frame(i) => Place {
                level: self.frame_level(*i),
                at_in_world: self
                    .poses
                    .as_ref()
                    .and_then(|p| p.world_from_vehicle.get(*i).copied().flatten())
                    .map(|p| p.translation()),
            },
            Selection::Anchor(i) => match self.project.editable.anchors.get(*i) {
                Some(a) => Place {
                    level: self.level_of_frame_id(&a.frame_id),
                    at_in_world: Some([a.pose.x, a.pose.y]),
                },
                None => none,
            },
            Selection::Result { run, index } => {
                match self
                    .project
                    .runs
                    .get(*run)
                    .and_then(|r| r.results.get(*index))
                {
                    Some(q) => Place {
                        level: Some(q.level.clone()),
                        at_in_world: Some(q.refined.translation()),
                    },
                    None => none,
                }
            }
            Selection::Node(i) => match survey.and_then(|s| s.graph.as_ref()?.nodes.get(*i)) {
                Some(n) => Place {
                    level: self.gallery_level(n.gallery.as_deref()).cloned(),
                    at_in_world: Some([n.position[0], n.position[1]]),
                },
                None => none,
            },
            Selection::AccessPoint(i) => match survey.and_then(|s| s.access_points.get(*i)) {
                Some(ap) => Place {
                    level: self.gallery_level(Some(&ap.gallery)).cloned(),
                    at_in_world: Some([ap.position[0], ap.position[1]]),
                },
                None => none,
            },
            Selection::Marker(id) => {
                match survey.and_then(|s| s.markers.iter().find(|m| m.marker_id == *id)) {
                    Some(m) => Place {
                        level: Some(m.level.clone()),
                        at_in_world: Some(m.world_from_marker.translation()),
                    },
                    None => none,
                }
            }
            Selection::Edge((_, from, _)) => {
                let frame = survey.and_then(|s| s.frames.iter().position(|f| f.frame_id == *from));
                match frame {
                    Some(i) => self.place_of(&Selection::Frame(i)),
                    None => none,
                }
            }
        }
    }

    /// Selects `selection` from a list or table: the canvas switches to the item's
    /// level (saying so) and centres on it.
    pub fn select_and_show(&mut self, selection: Selection) {
        let place = self.place_of(&selection);
        self.selection = Some(selection);
        self.show_place(&place);
    }

    /// Switches to `place`'s level (with a message when it changes) and centres there.
    pub fn show_place(&mut self, place: &Place) {
        if let Some(level) = &place.level
            && level.is_some()
            && *level != self.level_name()
            && let Some(i) = self.level_index(level)
        {
            self.level = i;
            self.notify(format!(
                "showing level {}, where the selection is",
                level.as_deref().unwrap_or("")
            ));
        }
        if let Some(at) = place.at_in_world {
            self.view.centre_in_world = at;
        }
    }

    /// The Wi-Fi scan `scan` selected: the canvas shows the level of its most likely
    /// node and centres on that node.
    pub fn show_scan(&mut self, scan: usize) {
        let best = self
            .rssi
            .as_ref()
            .and_then(|r| r.scans.get(scan))
            .and_then(|s| s.likelihood.best_node);
        if let Some(node) = best {
            let place = self.place_of(&Selection::Node(node));
            self.show_place(&place);
        }
    }

    /// `Err` with the message to show when an item of `level` (named `what`) would be
    /// placed on the shown level, another one.
    pub fn check_same_level(&self, what: &str, level: &Option<String>) -> Result<(), String> {
        let shown = self.level_name();
        if level.is_some() && *level != shown {
            return Err(format!(
                "{what} is on level {}, the map shows {}: switch to {} to place it",
                level.as_deref().unwrap_or(""),
                shown.as_deref().unwrap_or("no level"),
                level.as_deref().unwrap_or("")
            ));
        }
        Ok(())
    }
}
