//! The curator's edits in the studio: the survey as the project curates it (its
//! exclusions and masks in place of the files'), excluding a frame and bringing it
//! back, and writing the edits to the survey's `exclusions.csv` and `masks.geojson`.

use super::Studio;
use super::project::EditKind;
use std::sync::Arc;
use timtam_core::Survey;
use timtam_core::survey::Exclusion;

impl Studio {
    /// The frames the project leaves out of the map now (its edits, else the survey's).
    pub fn exclusions(&self) -> Vec<Exclusion> {
        match (&self.project.editable.exclusions, &self.survey) {
            (Some(e), _) => e.clone(),
            (None, Some(s)) => s.exclusions.clone(),
            (None, None) => Vec::new(),
        }
    }

    /// The survey with the project's exclusions and masks: what builds and runs use.
    pub fn curated_survey(&self) -> Option<Arc<Survey>> {
        let survey = self.survey.as_ref()?;
        let (exclusions, masks) = (self.exclusions(), self.masks());
        if exclusions == survey.exclusions && masks == survey.masks {
            return Some(survey.clone());
        }
        Some(Arc::new(
            survey.with_exclusions(exclusions).with_masks(masks),
        ))
    }

    /// Leaves frame `frame_id` out of the map (or brings it back), as an undoable edit.
    pub fn set_excluded(&mut self, frame_id: &str, excluded: bool, reason: &str) {
        let mut list = self.exclusions();
        let was = list.iter().any(|e| e.frame_id == frame_id);
        if was == excluded {
            return;
        }
        list.retain(|e| e.frame_id != frame_id);
        if excluded {
            list.push(Exclusion {
                frame_id: frame_id.to_string(),
                reason: reason.trim().to_string(),
            });
        }
        let label = if excluded {
            format!("Exclude {frame_id}")
        } else {
            format!("Bring back {frame_id}")
        };
        self.edit(EditKind::Curation, &label, |e| e.exclusions = Some(list));
    }

    /// Writes the project's exclusions and masks into the survey folder (each file
    /// atomically; an empty list removes its file).
    pub fn write_curation(&mut self) {
        let Some(survey) = self.curated_survey() else {
            return;
        };
        match survey.data.write_curation(&survey.root) {
            Ok(()) => self.notify(format!(
                "wrote {} exclusions and {} masks to {}",
                survey.exclusions.len(),
                survey.masks.len(),
                survey.root.display()
            )),
            Err(e) => self.notify_error(format!("writing the curation: {e}")),
        }
    }

    /// The reference poses' warnings and skipped frames become the survey's problems;
    /// said once, not at every rebuild an anchor drag starts.
    pub(super) fn take_pose_problems(&mut self, poses: &timtam_core::anchors::ReferencePoses) {
        let problems: Vec<String> = poses
            .warnings
            .iter()
            .map(|w| w.to_string())
            .chain(
                poses
                    .skipped
                    .iter()
                    .map(|s| format!("skipped frame {}: {}", s.frame_id, s.reason)),
            )
            .collect();
        if !problems.is_empty() && problems != self.pose_problems {
            self.notify_error(format!(
                "the reference poses have {} problems (see Survey problems)",
                problems.len()
            ));
        }
        self.pose_problems = problems;
    }
}
