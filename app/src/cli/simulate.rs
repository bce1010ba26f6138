//! `timtam simulate`: a complete simulated survey log.

use super::{number_in, progress_bar};
use anyhow::{Context, Result};
use clap::ValueEnum;
use std::path::PathBuf;
use timtam_core::simulate::{self, ImageFormat, SimConfig, SimLens};

#[derive(Clone, Copy, ValueEnum)]
pub enum LensArg {
    /// Pinhole with OpenCV radial-tangential distortion (f = 300 px, k1 = -0.2).
    Pinhole,
    /// Equidistant fisheye (f = 270 px).
    Fisheye,
    /// A wide-angle pinhole with strong barrel distortion.
    Wide,
}

impl From<LensArg> for SimLens {
    fn from(lens: LensArg) -> SimLens {
        match lens {
            LensArg::Pinhole => SimLens::Pinhole,
            LensArg::Fisheye => SimLens::Fisheye,
            LensArg::Wide => SimLens::Wide,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub enum FormatArg {
    /// 8-bit grey PNG (lossless).
    Png,
    /// JPEG at --jpeg-quality.
    Jpeg,
}

/// `timtam simulate`'s arguments.
#[derive(clap::Args)]
pub struct SimulateArgs {
    /// Output folder (created; existing files of a survey are replaced).
    pub out: PathBuf,
    /// Seed of everything random: the mine, the ceiling, the runs, the noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Length of the main drift; the other galleries scale with it.
    #[arg(long = "length-m", default_value_t = 60.0)]
    pub length_m: f64,
    /// A photograph to use as the ceiling's texture (tiled, mirrored).
    #[arg(long)]
    pub texture: Option<PathBuf>,
    /// Metres one texture pixel covers (default: the photo's shorter side spans 6 m).
    #[arg(long = "texture-m-per-px", value_parser = number_in(1e-5, 1.0, "m"))]
    pub texture_m_per_px: Option<f64>,
    /// The cameras' lens.
    #[arg(long, value_enum, default_value = "pinhole")]
    pub lens: LensArg,
    /// Number of upward cameras: 1 (middle) or 3 (left, middle, right).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=3))]
    pub cameras: u8,
    /// How the frames are written.
    #[arg(long = "image-format", value_enum, default_value = "png")]
    pub image_format: FormatArg,
    /// JPEG quality, 1 to 100 (with --image-format jpeg).
    #[arg(long = "jpeg-quality", default_value_t = 90, value_parser = clap::value_parser!(u8).range(1..=100))]
    pub jpeg_quality: u8,
    /// Distance between the mapping run's reference frames.
    #[arg(long = "ref-spacing-m", default_value_t = 0.5, value_parser = number_in(0.05, 50.0, "m"))]
    pub ref_spacing_m: f64,
    /// Distance between the localisation run's query frames.
    #[arg(long = "query-spacing-m", default_value_t = 2.0, value_parser = number_in(0.05, 500.0, "m"))]
    pub query_spacing_m: f64,
    /// Coarse-estimate noise sigmas for queries: axial metres.
    #[arg(long = "coarse-axial-m", default_value_t = 0.5, value_parser = number_in(0.0, 100.0, "m"))]
    pub coarse_axial_m: f64,
    /// Coarse-estimate noise: traverse metres.
    #[arg(long = "coarse-traverse-m", default_value_t = 0.2, value_parser = number_in(0.0, 100.0, "m"))]
    pub coarse_traverse_m: f64,
    /// Coarse-estimate noise: heading degrees.
    #[arg(long = "coarse-heading-deg", default_value_t = 3.0, value_parser = number_in(0.0, 180.0, "°"))]
    pub coarse_heading_deg: f64,
    /// Wheel slip: over 6 % of the mapping run odometry reports 60 % of the motion.
    #[arg(long)]
    pub slip: bool,
    /// Survey marks (AprilTag 36h11) on the ceiling every this many metres along the
    /// mapping run, written to markers.csv.
    #[arg(long = "marker-spacing-m", value_parser = number_in(0.2, 1e4, "m"))]
    pub marker_spacing_m: Option<f64>,
    /// Edge of the marks' black square.
    #[arg(long = "marker-size-m", default_value_t = 0.25, value_parser = number_in(0.05, 2.0, "m"))]
    pub marker_size_m: f64,
    /// Write no operator anchors (anchors.csv, surveyed frames): the markers, if any,
    /// anchor the map alone.
    #[arg(long = "no-anchors")]
    pub no_anchors: bool,
    /// Which run of the mine: 1 the first day's mapping and query runs; 2 or later a
    /// run a week apart each over the same ceiling (the same seed), for
    /// `timtam build DAY1 DAY2`: the upper drift has advanced 6 m, a 1.5 m² patch of the
    /// back has changed, the path and lighting differ, and there are no anchors.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=52))]
    pub day: u32,
    /// Height of the ceiling's relief over metres (the mosaic assumes a plane; 0 makes
    /// the back that plane), decimetre-scale relief in proportion.
    #[arg(long = "ceiling-relief-m", default_value_t = timtam_core::simulate::ceiling::DEFAULT_RELIEF_M, value_parser = number_in(0.0, 0.5, "m"))]
    pub ceiling_relief_m: f64,
    /// Make the back rock whose height varies with this standard deviation (metres):
    /// bumps from decimetres to metres across and the over-break steps of blast rounds,
    /// in place of the smooth relief. 0 keeps the smooth relief.
    #[arg(long = "ceiling-rock-m", default_value_t = 0.0, value_parser = number_in(0.0, 0.3, "m"))]
    pub ceiling_rock_m: f64,
    /// Vary the query vehicle's speed about its 2.5 m/s by this fraction (a smooth
    /// profile over 8 and 21 m of the way); 0 keeps it steady.
    #[arg(long = "query-speed-variation", default_value_t = 0.0, value_parser = number_in(0.0, 0.9, ""))]
    pub query_speed_variation: f64,
    /// Noise of the operator's anchors' positions, per axis (their headings' is 0.1°
    /// per 3 mm of it; 0 puts them on the truth).
    #[arg(long = "anchor-sigma-m", default_value_t = timtam_core::simulate::DEFAULT_ANCHOR_SIGMA_M, value_parser = number_in(0.0, 1.0, "m"))]
    pub anchor_sigma_m: f64,
}

pub fn simulate(args: &SimulateArgs) -> Result<()> {
    let out = &args.out;
    let config = SimConfig {
        seed: args.seed,
        length_m: args.length_m,
        reference_spacing_m: args.ref_spacing_m,
        query_spacing_m: args.query_spacing_m,
        coarse_sigma: [
            args.coarse_axial_m,
            args.coarse_traverse_m,
            args.coarse_heading_deg.to_radians(),
        ],
        lens: args.lens.into(),
        cameras: args.cameras as usize,
        image_format: match args.image_format {
            FormatArg::Png => ImageFormat::Png,
            FormatArg::Jpeg => ImageFormat::Jpeg,
        },
        jpeg_quality: args.jpeg_quality,
        render_images: true,
        texture: args.texture.clone(),
        texture_metres_per_pixel: args.texture_m_per_px,
        slip: args.slip,
        marker_spacing_m: args.marker_spacing_m,
        marker_size_m: args.marker_size_m,
        anchors: !args.no_anchors,
        day: args.day,
        ceiling_relief_m: args.ceiling_relief_m,
        ceiling_rock_m: args.ceiling_rock_m,
        query_speed_variation: args.query_speed_variation,
        anchor_sigma_m: args.anchor_sigma_m,
    };
    let bar = progress_bar("rendering frames");
    let data = simulate::simulate_with_progress(&config, out, &|done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })
    .with_context(|| format!("simulating into {}", out.display()))?;
    bar.finish_and_clear();
    let refs = data
        .frames
        .iter()
        .filter(|f| f.role == timtam_core::Role::Reference)
        .count();
    eprintln!(
        "wrote {}: {} reference and {} query frames, {} anchors, {} markers, {} access points, {} scans",
        out.display(),
        refs,
        data.frames.len() - refs,
        data.all_anchors().len(),
        data.markers.len(),
        data.access_points.len(),
        data.scans.len()
    );
    Ok(())
}
