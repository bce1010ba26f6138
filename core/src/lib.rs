//! timtam-core: everything timtam knows about ceiling-mosaic maps of mine tunnels and
//! single-camera localisation, with no GUI. The desktop studio and the `timtam` command
//! line are thin shells over this crate.
//!
//! Modules, in the order data flows through them:
//! - [`survey`]: the `timtam-survey/1` log (manifest, frames, anchors, Wi-Fi, pose graph).
//! - [`bag`]: ROS 2 bags (MCAP, sqlite3) imported into a survey log.
//! - [`camera`]: pinhole and fisheye lens models and the pixel ↔ ceiling-plane mapping.
//! - [`relief`]: the back's height over the nominal ceiling plane, and where a mapped
//!   pixel of it is seen.
//! - [`wifi`]: path-loss model, its fit, and scan likelihoods over the pose graph.
//! - [`gate`]: the refinement's confidence model, and a map's calibration of it.
//! - [`pipeline`], [`report`]: the jobs a user runs end to end and the reports they write.
//! - [`runs`]: maps from several runs: registering a later run to the map, extension,
//!   change.
//! - [`plan`]: the mine plan (DXF) and the mine grid (`control.csv`), and the
//!   trajectory checked against the plan.
//! - [`export`]: GeoJSON, g2o and Rerun recordings for other tools.
//! - [`simulate`]: a deterministic survey simulator (ceiling texture, mine, runs, Wi-Fi).
//! - [`geometry`], [`error`], [`io`], [`imageio`], [`rng`]: shared foundations.

pub mod anchors;
pub mod bag;
pub mod camera;
pub mod colormap;
pub mod cpu;
pub mod error;
pub mod evaluate;
pub mod export;
pub mod fuzz;
pub mod gate;
pub mod geometry;
pub mod grid;
pub mod imageio;
pub mod io;
pub mod map;
pub mod markers;
pub mod mosaic;
pub mod params;
pub mod pipeline;
pub mod plan;
pub mod plots;
pub mod preprocess;
pub mod provenance;
pub mod raster;
pub mod refine;
pub mod register;
pub mod relief;
pub mod report;
pub mod rng;
pub mod runs;
pub mod simulate;
pub mod survey;
pub mod wifi;

pub use camera::{Camera, Intrinsics, Lens};
pub use error::{FormatError, Location, Warning};
pub use geometry::Pose2;
pub use survey::{Frame, Role, Survey, SurveyData};
