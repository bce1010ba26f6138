//! Entry points for fuzzing the readers. Each [`Target`] takes arbitrary bytes as one
//! input file of a small, valid survey or map (a [`Scratch`] folder), and runs what the
//! command line runs on it: load, and where that succeeds, solve the poses, build,
//! refine, evaluate and localise. An error is a fine answer; a panic, a hang or an
//! unbounded allocation is a bug. `tests/fuzz.rs` runs every target for a fixed budget
//! in CI, and `fuzz/` holds the same targets for cargo-fuzz's long runs.

use crate::error::{FormatError, Result};
use crate::map::Map;
use crate::params::Params;
use crate::report::{self, CoarseSpec};
use crate::survey::{ImageCheck, Survey};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// One input file a fuzz target replaces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    SurveyJson,
    FramesCsv,
    AnchorsCsv,
    GalleriesCsv,
    AccessPointsCsv,
    RssiCsv,
    NodesCsv,
    EdgesCsv,
    G2o,
    Params,
    MapJson,
    /// A frame's image (PNG or JPEG bytes), decoded as the build decodes it.
    FrameImage,
    /// A map's 16-bit weight layer.
    WeightLayer,
    ExclusionsCsv,
    MasksGeojson,
    ControlCsv,
    /// The mine plan, read and checked against the fixture's map.
    PlanDxf,
}

impl Target {
    pub const ALL: [Target; 17] = [
        Target::SurveyJson,
        Target::FramesCsv,
        Target::AnchorsCsv,
        Target::GalleriesCsv,
        Target::AccessPointsCsv,
        Target::RssiCsv,
        Target::NodesCsv,
        Target::EdgesCsv,
        Target::G2o,
        Target::Params,
        Target::MapJson,
        Target::FrameImage,
        Target::WeightLayer,
        Target::ExclusionsCsv,
        Target::MasksGeojson,
        Target::ControlCsv,
        Target::PlanDxf,
    ];

    /// The target's name: the cargo-fuzz target and the corpus folder.
    pub fn name(self) -> &'static str {
        match self {
            Target::SurveyJson => "survey_json",
            Target::FramesCsv => "frames_csv",
            Target::AnchorsCsv => "anchors_csv",
            Target::GalleriesCsv => "galleries_csv",
            Target::AccessPointsCsv => "access_points_csv",
            Target::RssiCsv => "rssi_csv",
            Target::NodesCsv => "nodes_csv",
            Target::EdgesCsv => "edges_csv",
            Target::G2o => "graph_g2o",
            Target::Params => "params_json",
            Target::MapJson => "map_json",
            Target::FrameImage => "frame_image",
            Target::WeightLayer => "weight_layer",
            Target::ExclusionsCsv => "exclusions_csv",
            Target::MasksGeojson => "masks_geojson",
            Target::ControlCsv => "control_csv",
            Target::PlanDxf => "plan_dxf",
        }
    }

    pub fn from_name(name: &str) -> Option<Target> {
        Target::ALL.into_iter().find(|t| t.name() == name)
    }

    /// Whether inputs are text (the mutations that suit them differ).
    pub fn is_text(self) -> bool {
        !matches!(self, Target::FrameImage | Target::WeightLayer)
    }

    /// The file it replaces, relative to the scratch folder.
    fn file(self) -> &'static str {
        match self {
            Target::SurveyJson => "survey/survey.json",
            Target::FramesCsv => "survey/frames.csv",
            Target::AnchorsCsv => "survey/anchors.csv",
            Target::GalleriesCsv => "survey/galleries.csv",
            Target::AccessPointsCsv => "survey/access_points.csv",
            Target::RssiCsv => "survey/rssi.csv",
            Target::NodesCsv => "survey/nodes.csv",
            Target::EdgesCsv => "survey/edges.csv",
            Target::G2o => "survey-g2o/graph.g2o",
            Target::Params => "params.json",
            Target::MapJson => "map/map.json",
            Target::FrameImage => "survey/images/r1.png",
            Target::WeightLayer => "map/L1/weight.png",
            Target::ExclusionsCsv => "survey/exclusions.csv",
            Target::MasksGeojson => "survey/masks.geojson",
            Target::ControlCsv => "survey/control.csv",
            Target::PlanDxf => "survey/plan.dxf",
        }
    }
}

const WIDTH: u32 = 32;
const HEIGHT: u32 = 24;

const SURVEY_JSON: &str = r#"{
  "format": "timtam-survey/1",
  "name": "fuzz fixture",
  "cameras": [
    {"id": "cam", "width": 32, "height": 24, "model": "pinhole",
     "fx": 16.0, "fy": 16.0, "cx": 16.0, "cy": 12.0,
     "distortion": [-0.1, 0.01, 0.0, 0.0, 0.0],
     "mount": {"x": 0.1, "y": 0.0, "theta": 0.0},
     "ceiling_distance_m": 2.0}
  ]
}
"#;

const FRAMES_CSV: &str = "frame_id,time_s,camera,image,role,level,odom_x,odom_y,odom_theta,x,y,theta,coarse_x,coarse_y,coarse_theta,coarse_sigma_axial_m,coarse_sigma_traverse_m,coarse_sigma_theta_rad,gt_x,gt_y,gt_theta
r0,0,cam,images/r0.png,reference,L1,0,0,0,,,,,,,,,,0,0,0
r1,1,cam,images/r1.png,reference,L1,0.5,0,0.01,,,,,,,,,,0.5,0,0.01
r2,2,cam,images/r2.png,reference,L1,1.0,0.01,0.02,,,,,,,,,,1.0,0.01,0.02
r3,3,cam,images/r3.png,reference,L1,1.5,0.02,0.02,1.5,0.02,0.02,,,,,,,1.5,0.02,0.02
q0,4,cam,images/q0.png,query,L1,0.8,0,0,,,,0.85,0.05,0.01,0.3,0.1,0.02,0.75,0.0,0.0
q1,5,cam,images/q1.png,query,L1,1.2,0,0,,,,,,,,,,1.2,0.01,0.02
";

const ANCHORS_CSV: &str = "frame_id,x,y,theta\nr0,0,0,0\nr2,1.0,0.01,\n";
const EXCLUSIONS_CSV: &str = "frame_id,reason\nr1,blurred\n";
const MASKS_GEOJSON: &str = r#"{"type": "FeatureCollection", "features": [
 {"type": "Feature", "properties": {"kind": "no_map", "level": "L1"},
  "geometry": {"type": "Polygon", "coordinates": [[[0.2, -0.3], [0.4, -0.3], [0.4, 0.3], [0.2, 0.3], [0.2, -0.3]]]}},
 {"type": "Feature", "properties": {"kind": "no_match"},
  "geometry": {"type": "Polygon", "coordinates": [[[0.9, -0.5], [1.1, -0.5], [1.1, 0.5], [0.9, 0.5], [0.9, -0.5]],
   [[0.95, -0.1], [0.95, 0.1], [1.05, 0.1], [1.05, -0.1], [0.95, -0.1]]]}}]}
"#;
const CONTROL_CSV: &str = "point_id,x,y,grid_e,grid_n\nA,0,0,500000,7000000\nB,1.5,0.02,500001.4271,7000000.4624\nC,0.75,1.5,500000.2732,7000001.6546\nD,0,-1.5,500000.4433,6999998.567\n";
/// A plan in the grid of `CONTROL_CSV`: a centreline (LWPOLYLINE with a bulge), walls
/// (LINE, ARC), a CIRCLE, a block inserted twice, a TEXT it does not read.
const PLAN_DXF: &str = "0\nSECTION\n2\nTABLES\n0\nTABLE\n2\nLAYER\n0\nLAYER\n2\nL1_CL\n70\n0\n0\nENDTAB\n0\nENDSEC\n0\nSECTION\n2\nBLOCKS\n0\nBLOCK\n2\nBOLT\n10\n0\n20\n0\n0\nCIRCLE\n8\n0\n10\n0\n20\n0\n40\n0.05\n0\nENDBLK\n0\nENDSEC\n0\nSECTION\n2\nENTITIES\n0\nLWPOLYLINE\n8\nL1_CL\n90\n3\n70\n0\n10\n499999.9\n20\n6999999.97\n10\n500000.8\n20\n7000000.25\n42\n0.1\n10\n500001.5\n20\n7000000.5\n0\nLINE\n8\nWALL_L1\n10\n499999.5\n20\n7000001\n11\n500001\n21\n7000001.5\n0\nARC\n8\nWALL_L1\n10\n500000\n20\n7000000\n40\n2\n50\n10\n51\n80\n0\nINSERT\n8\nBOLTS\n2\nBOLT\n10\n500000.5\n20\n7000000.5\n70\n2\n44\n0.5\n0\nTEXT\n8\nNOTES\n10\n500000\n20\n7000000\n1\nD1\n0\nENDSEC\n0\nEOF\n";
const GALLERIES_CSV: &str = "gallery,z_min,z_max,width_m\ng1,-5,5,10\n";
const ACCESS_POINTS_CSV: &str = "bssid,x,y,z,normal_x,normal_y,gallery,rssi_d0_dbm,eta\naa:bb:cc:00:00:01,0,-2,1,0,1,g1,-38,2.1\naa:bb:cc:00:00:02,2,2,1,0,-1,g1,,\n";
const RSSI_CSV: &str = "time_s,bssid,rssi_dbm,gt_x,gt_y,gt_z\n4,aa:bb:cc:00:00:01,-45,0.75,0,0\n4,aa:bb:cc:00:00:02,-50,0.75,0,0\n5,aa:bb:cc:00:00:02,-47,1.2,0,0\n5,ff:ff:ff:00:00:09,-60,1.2,0,0\n";
const NODES_CSV: &str = "node_id,x,y,z,gallery\nn0,0,0,0,g1\nn1,0.75,0,0,g1\nn2,1.5,0,0,g1\n";
const EDGES_CSV: &str = "from,to\nn0,n1\nn1,n2\n";
const GRAPH_G2O: &str = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0.75 0 0\nVERTEX_SE3:QUAT 2 1.5 0 0 0 0 0 1\nEDGE_SE2 0 1 0.75 0 0 1 0 0 1 0 1\nFIX 0\n";
const PARAMS_JSON: &str = r#"{"mosaic": {"resolution_m": 0.05, "l_patch": 5, "max_level_pixels": 4000000},
 "refine": {"axial_m": 0.3, "traverse_m": 0.2, "rot_rad": 0.02, "rot_step_rad": 0.01, "query_width_m": 1.0, "query_height_m": 0.8,
            "confidence": "ratio"}}
"#;

/// A scratch folder holding a small valid survey (`survey/`, and `survey-g2o/` with a
/// g2o pose graph), its map (`map/`) and parameters (`params.json`), each file of which
/// a target replaces with its input and restores afterwards.
pub struct Scratch {
    root: PathBuf,
    originals: Vec<(Target, Vec<u8>)>,
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent() {
        crate::io::create_dir_all(parent)?;
    }
    std::fs::write(path, bytes).map_err(|e| FormatError::io(path, e))
}

/// A frame of the fixture: a smooth pattern that moves with the vehicle, so the build
/// and the refinement have something to match.
fn frame_pixels(shift: f64) -> Vec<u8> {
    let mut out = Vec::with_capacity((WIDTH * HEIGHT) as usize);
    for v in 0..HEIGHT {
        for u in 0..WIDTH {
            let x = u as f64 + shift * 8.0;
            let value = 128.0 + 60.0 * (x * 0.7).sin() * (v as f64 * 0.5).cos();
            out.push(value.clamp(0.0, 255.0) as u8);
        }
    }
    out
}

impl Scratch {
    /// Writes the fixture into `root` (created if need be) and builds its map.
    pub fn new(root: &Path) -> Result<Scratch> {
        let survey = root.join("survey");
        for (name, text) in [
            ("survey.json", SURVEY_JSON),
            ("frames.csv", FRAMES_CSV),
            ("anchors.csv", ANCHORS_CSV),
            ("galleries.csv", GALLERIES_CSV),
            ("access_points.csv", ACCESS_POINTS_CSV),
            ("rssi.csv", RSSI_CSV),
            ("nodes.csv", NODES_CSV),
            ("edges.csv", EDGES_CSV),
            ("exclusions.csv", EXCLUSIONS_CSV),
            ("masks.geojson", MASKS_GEOJSON),
            ("control.csv", CONTROL_CSV),
            ("plan.dxf", PLAN_DXF),
        ] {
            write(&survey.join(name), text.as_bytes())?;
        }
        crate::io::create_dir_all(&survey.join("images"))?;
        for (name, shift) in [
            ("r0", 0.0),
            ("r1", 0.5),
            ("r2", 1.0),
            ("r3", 1.5),
            ("q0", 0.75),
            ("q1", 1.2),
        ] {
            let path = survey.join("images").join(format!("{name}.png"));
            crate::imageio::save_png_u8(&path, WIDTH, HEIGHT, &frame_pixels(shift))?;
        }
        let g2o = root.join("survey-g2o");
        for name in ["survey.json", "frames.csv", "galleries.csv"] {
            let bytes =
                std::fs::read(survey.join(name)).map_err(|e| FormatError::io(&survey, e))?;
            write(&g2o.join(name), &bytes)?;
        }
        write(&g2o.join("graph.g2o"), GRAPH_G2O.as_bytes())?;
        crate::io::create_dir_all(&g2o.join("images"))?;
        write(&root.join("params.json"), PARAMS_JSON.as_bytes())?;
        let params = Params::parse(&root.join("params.json"), PARAMS_JSON)?;
        let loaded = Survey::load(&survey)?;
        crate::pipeline::build_map(
            &loaded,
            &params,
            &root.join("map"),
            &mut |_| {},
            &AtomicBool::new(false),
        )
        .map_err(|e| FormatError::invalid(crate::error::Location::file(root), e.to_string()))?;
        let mut originals = Vec::new();
        for target in Target::ALL {
            let path = root.join(target.file());
            let bytes = std::fs::read(&path).map_err(|e| FormatError::io(&path, e))?;
            originals.push((target, bytes));
        }
        Ok(Scratch {
            root: root.to_path_buf(),
            originals,
        })
    }

    /// The fixture's own file for a target: the first seed of its corpus.
    pub fn original(&self, target: Target) -> &[u8] {
        self.originals
            .iter()
            .find(|(t, _)| *t == target)
            .map(|(_, b)| b.as_slice())
            .unwrap_or_default()
    }

    /// Runs `target` on `input`, then restores the fixture. Returns what the reader
    /// said (for the corpus and the tests); it must never panic.
    pub fn run(&self, target: Target, input: &[u8]) -> Outcome {
        let path = self.root.join(target.file());
        if let Err(e) = std::fs::write(&path, input) {
            return Outcome::Refused(format!("writing the input: {e}"));
        }
        let outcome = self.exercise(target);
        if let Err(e) = std::fs::write(&path, self.original(target)) {
            return Outcome::Refused(format!("restoring {}: {e}", path.display()));
        }
        outcome
    }

    fn exercise(&self, target: Target) -> Outcome {
        let params_path = self.root.join("params.json");
        let params = match Params::load(&params_path) {
            Ok(p) => p,
            Err(e) => return Outcome::Refused(e.to_string()),
        };
        match target {
            Target::MapJson | Target::WeightLayer => {
                let map = match Map::load(&self.root.join("map")) {
                    Ok(m) => m,
                    Err(e) => return Outcome::Refused(e.to_string()),
                };
                for level in &map.manifest.levels {
                    if let Err(e) = map.read_layers(level) {
                        return Outcome::Refused(e.to_string());
                    }
                }
                Outcome::Accepted
            }
            Target::ControlCsv => {
                let survey = match Survey::load_with(&self.root.join("survey"), ImageCheck::None) {
                    Ok(s) => s,
                    Err(e) => return Outcome::Refused(e.to_string()),
                };
                match crate::plan::grid::survey_grid(&survey, params.grid.model) {
                    Ok(_) => Outcome::Accepted,
                    Err(e) => Outcome::Refused(e.to_string()),
                }
            }
            Target::PlanDxf => {
                let checked = Map::load(&self.root.join("map")).and_then(|map| {
                    let plan = crate::plan::Plan::load(&self.root.join(target.file()))?;
                    crate::pipeline::plan::check_map_against_plan(&map, &plan, None, None)?;
                    crate::export::dxf::content_of_map(&map)
                });
                match checked {
                    Ok(_) => Outcome::Accepted,
                    Err(e) => Outcome::Refused(e.to_string()),
                }
            }
            _ => {
                let dir = if target == Target::G2o {
                    "survey-g2o"
                } else {
                    "survey"
                };
                let survey = match Survey::load_with(&self.root.join(dir), ImageCheck::Headers) {
                    Ok(s) => s,
                    Err(e) => return Outcome::Refused(e.to_string()),
                };
                run_jobs(&survey, &params)
            }
        }
    }
}

/// What a target said of an input.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// Loaded, and every job ran (a job may still have refused the data).
    Accepted,
    /// Refused with this error.
    Refused(String),
}

/// The jobs the command line runs on a loaded survey: `eval` (build, refine with the
/// survey's coarse poses and with Wi-Fi, evaluate) and `rssi`.
fn run_jobs(survey: &Survey, params: &Params) -> Outcome {
    let cancel = AtomicBool::new(false);
    let mut refused = None;
    for mode in [report::CoarseMode::Survey, report::CoarseMode::Wifi] {
        let spec = CoarseSpec {
            mode,
            ..Default::default()
        };
        if let Err(e) = report::evaluate_survey(
            survey,
            "fuzz".into(),
            params,
            &spec,
            &mut |_| {},
            &|_, _| {},
            &cancel,
        ) {
            refused.get_or_insert(e.to_string());
        }
    }
    if let Err(e) = crate::wifi::localise_survey(survey, &params.wifi) {
        refused.get_or_insert(e.to_string());
    }
    match refused {
        Some(e) => Outcome::Refused(e),
        None => Outcome::Accepted,
    }
}
