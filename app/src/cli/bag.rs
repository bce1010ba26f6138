//! `timtam import-bag`: a ROS 2 bag (MCAP, rosbag2 folder, sqlite3) to a survey log.

use super::number_in;
use anyhow::{Context, Result};
use clap::ValueEnum;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use timtam_core::bag::{Bag, ImportOptions, ReadEnd, import_bag};
use timtam_core::survey::Role;

#[derive(Clone, Copy, ValueEnum)]
pub enum RoleArg {
    Reference,
    Query,
}

/// `timtam import-bag`'s arguments.
#[derive(clap::Args)]
pub struct ImportBagArgs {
    /// An `.mcap` or `.db3` file, or a rosbag2 folder.
    pub bag: PathBuf,
    /// The survey folder to write (replaced whole when the import succeeds).
    #[arg(long, required_unless_present = "list")]
    pub out: Option<PathBuf>,
    /// Print the bag's topics, types and message counts, and stop.
    #[arg(long)]
    pub list: bool,
    /// `sensor_msgs/msg/Image` or `CompressedImage` topic (default: the only one).
    #[arg(long = "image-topic")]
    pub image_topic: Option<String>,
    /// `sensor_msgs/msg/CameraInfo` topic (default: the only one).
    #[arg(long = "camera-info-topic")]
    pub camera_info_topic: Option<String>,
    /// `nav_msgs/msg/Odometry` topic of the vehicle (default: the only one besides
    /// --gt-topic).
    #[arg(long = "odom-topic")]
    pub odom_topic: Option<String>,
    /// A `nav_msgs/msg/Odometry` topic in the world frame: fills the ground truth.
    #[arg(long = "gt-topic")]
    pub gt_topic: Option<String>,
    /// Distance from the camera up to the ceiling.
    #[arg(long = "ceiling-distance-m", required_unless_present = "list", value_parser = number_in(0.01, 999.0, "m"))]
    pub ceiling_distance_m: Option<f64>,
    /// Keep a frame every this many metres of odometry travel.
    #[arg(long = "keyframe-m", default_value_t = ImportOptions::default().keyframe_m, value_parser = number_in(0.0, 100.0, "m"))]
    pub keyframe_m: f64,
    /// ... or every this many radians of turn.
    #[arg(long = "keyframe-rad", default_value_t = ImportOptions::default().keyframe_rad, value_parser = number_in(0.0, 7.0, "rad"))]
    pub keyframe_rad: f64,
    /// What the frames are: reference frames for a map, or queries to localise.
    #[arg(long, value_enum, default_value = "reference")]
    pub role: RoleArg,
    /// The survey's name (default: the bag's file name).
    #[arg(long)]
    pub name: Option<String>,
    /// Start of the time range, seconds after the first image.
    #[arg(long, value_parser = number_in(0.0, 1e9, "s"))]
    pub start: Option<f64>,
    /// End of the time range, seconds after the first image.
    #[arg(long, value_parser = number_in(0.0, 1e9, "s"))]
    pub end: Option<f64>,
    /// Also write the import's report (JSON).
    #[arg(long)]
    pub json: Option<PathBuf>,
}

pub fn import(args: &ImportBagArgs) -> Result<()> {
    let bag = Bag::open(&args.bag).with_context(|| format!("opening {}", args.bag.display()))?;
    for w in &bag.warnings {
        eprintln!("warning: {w}");
    }
    if args.list {
        let (topics, end) = bag.topics()?;
        let width = topics
            .iter()
            .map(|t| t.name.len())
            .max()
            .unwrap_or(5)
            .max(5);
        let type_width = topics
            .iter()
            .map(|t| t.type_name.len())
            .max()
            .unwrap_or(4)
            .max(4);
        println!(
            "{:width$}  {:type_width$}  {:>8}",
            "topic", "type", "messages"
        );
        for t in &topics {
            println!(
                "{:width$}  {:type_width$}  {:>8}",
                t.name, t.type_name, t.count
            );
        }
        if let ReadEnd::Truncated { at_byte, why } = end {
            eprintln!(
                "warning: the bag is cut short after {at_byte} bytes ({why}): counts are of what it holds"
            );
        }
        return Ok(());
    }
    let (Some(out), Some(ceiling_distance_m)) = (&args.out, args.ceiling_distance_m) else {
        anyhow::bail!("--out and --ceiling-distance-m are required to import");
    };
    let options = ImportOptions {
        image_topic: args.image_topic.clone(),
        camera_info_topic: args.camera_info_topic.clone(),
        odom_topic: args.odom_topic.clone(),
        gt_topic: args.gt_topic.clone(),
        ceiling_distance_m,
        keyframe_m: args.keyframe_m,
        keyframe_rad: args.keyframe_rad,
        role: match args.role {
            RoleArg::Reference => Role::Reference,
            RoleArg::Query => Role::Query,
        },
        name: args.name.clone(),
        start_s: args.start,
        end_s: args.end,
    };
    let bar = super::progress_bar("importing");
    bar.set_length(bag.total_bytes.max(1) * 2);
    let cancel = AtomicBool::new(false);
    let report = import_bag(
        &bag,
        &options,
        out,
        &mut |p| {
            bar.set_position((p.pass.saturating_sub(1) as u64) * bag.total_bytes + p.bytes);
        },
        &cancel,
    )
    .with_context(|| format!("importing {}", args.bag.display()))?;
    bar.finish_and_clear();
    for p in &report.problems {
        eprintln!("warning: {p}");
    }
    if report.problems_not_listed > 0 {
        eprintln!(
            "warning: {} more problems not listed",
            report.problems_not_listed
        );
    }
    if let Some(json) = &args.json {
        let text = serde_json::to_string_pretty(&report)? + "\n";
        timtam_core::io::write_atomic(json, text.as_bytes())?;
    }
    println!(
        "{} -> {}: {}; {:.0} images/s, {:.0} MB/s",
        args.bag.display(),
        out.display(),
        report.describe(),
        report.images_seen as f64 / report.seconds.max(1e-9),
        report.bytes as f64 / 1e6 / report.seconds.max(1e-9)
    );
    Ok(())
}

/// `timtam bench import`: images and megabytes per second, and the peak memory, of an
/// import into a scratch folder (removed afterwards).
pub fn bench(bag_path: &std::path::Path, keyframe_m: f64) -> Result<()> {
    let bag = Bag::open(bag_path).with_context(|| format!("opening {}", bag_path.display()))?;
    let scratch = std::env::temp_dir().join(format!("timtam-bench-import-{}", std::process::id()));
    let options = ImportOptions {
        keyframe_m,
        ..Default::default()
    };
    let result = import_bag(
        &bag,
        &options,
        &scratch,
        &mut |_| {},
        &AtomicBool::new(false),
    );
    let _ = std::fs::remove_dir_all(&scratch);
    let report = result.with_context(|| format!("importing {}", bag_path.display()))?;
    let peak = super::bench::peak_rss_mib().unwrap_or(f64::NAN);
    println!(
        "{}: {:.0} MB, {} images, {} frames written (keyframe {} m): {:.2} s, {:.0} images/s, {:.0} MB/s, peak memory {:.0} MiB",
        bag_path.display(),
        report.bytes as f64 / 1e6,
        report.images_seen,
        report.frames,
        keyframe_m,
        report.seconds,
        report.images_seen as f64 / report.seconds.max(1e-9),
        report.bytes as f64 / 1e6 / report.seconds.max(1e-9),
        peak
    );
    Ok(())
}
