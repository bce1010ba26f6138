//! The fuzz targets of `timtam_core::fuzz`, run for a fixed budget: each target's
//! corpus (the fixture's own file, `fuzz/corpus/TARGET/` seeded from the sample survey,
//! and the regression inputs below) and then seeded random mutations of it, until the
//! budget is spent. A panic fails the test and leaves the input under
//! `target/fuzz-failures/`.
//!
//! `TIMTAM_FUZZ_SECONDS` sets the budget per target (default 4 s, what CI runs);
//! `TIMTAM_FUZZ_TARGETS=a,b` runs only those; `TIMTAM_FUZZ_SEED` varies the mutations.
//! A long run: `TIMTAM_FUZZ_SECONDS=600 cargo test --test fuzz --release
//! -- --nocapture`; coverage-guided runs use cargo-fuzz (`fuzz/README.md`).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use timtam_core::fuzz::{Outcome, Scratch, Target};
use timtam_core::rng::Rng;

fn corpus_dir(target: Target) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../fuzz/corpus")
        .join(target.name())
}

/// Inputs that once crashed, exhausted memory or were silently accepted: they stay in
/// every run.
fn regressions(target: Target) -> Vec<Vec<u8>> {
    let frames = |row: &str| {
        format!(
            "frame_id,time_s,camera,image,role,level,odom_x,odom_y,odom_theta,x,y,theta\n{row}\n"
        )
        .into_bytes()
    };
    match target {
        Target::FramesCsv => vec![
            frames("r0,0,cam,images/r0.png,reference,L1,1e7,0,0,,,"),
            frames("r0,0,cam,images/r0.png,reference,L1,0,0,0,1e9,0,0"),
            frames("r0,0,cam,../outside.png,reference,L1,0,0,0,,,"),
            frames("r0,0,cam,/etc/passwd,reference,L1,0,0,0,,,"),
            frames(&format!("r0,0,cam,images/r0.png,reference,{},0,0,0,,,", "L".repeat(300))),
            b"\xef\xbb\xbfframe_id,camera,image,role\n".to_vec(),
            b"frame_id,camera,image,role\n".to_vec(),
        ],
        Target::AnchorsCsv => vec![
            b"frame_id,x,y,theta\nr0,1e12,0,0\n".to_vec(),
            b"frame_id,x,y,theta\nr1,1000,0,0\nr0,0,0,0\n".to_vec(),
        ],
        Target::SurveyJson => vec![
            br#"{"format":"timtam-survey/1","name":"x","cameras":[{"id":"cam","width":32,"height":24,"model":"pinhole","fx":1e308,"fy":16,"cx":16,"cy":12,"ceiling_distance_m":1e6}]}"#.to_vec(),
            br#"{"format":"timtam-survey/1","name":"x","cameras":[{"id":"cam","width":32,"height":24,"model":"pinhole","fx":"300","fy":16,"cx":16,"cy":12,"ceiling_distance_m":2,"mount":{"x":1e15,"y":0,"theta":0}}]}"#.to_vec(),
            b"\xef\xbb\xbf{}".to_vec(),
        ],
        Target::RssiCsv => vec![b"time_s,bssid,rssi_dbm\n4,aa:bb:cc:00:00:01,1e6\n".to_vec()],
        Target::Params => vec![
            b"[]".to_vec(),
            br#"{"refine":{"axial_m":1e300}}"#.to_vec(),
            br#"{"mosaic":{"resolution_m":0}}"#.to_vec(),
            format!(r#"{{"refine":{{"threshold":{}}}}}"#, "9".repeat(100_000)).into_bytes(),
        ],
        Target::MapJson => vec![
            br#"{"format":"timtam-map/1","levels":[{"layers":{"mosaic":"../../x.png"}}]}"#.to_vec(),
        ],
        Target::G2o => vec![b"EDGE_SE2 0 9 1 0 0 1 0 0 1 0 1\n".to_vec()],
        Target::PlanDxf => {
            let entities = |body: &str| format!("0\nSECTION\n2\nENTITIES\n{body}0\nENDSEC\n0\nEOF\n").into_bytes();
            vec![
                // A block that inserts itself, and a wide array of copies.
                b"0\nSECTION\n2\nBLOCKS\n0\nBLOCK\n2\nB\n0\nINSERT\n2\nB\n70\n100\n71\n100\n0\nLINE\n10\n0\n20\n0\n11\n1\n21\n0\n0\nENDBLK\n0\nENDSEC\n0\nSECTION\n2\nENTITIES\n0\nINSERT\n2\nB\n0\nENDSEC\n0\nEOF\n".to_vec(),
                // An arc of a kilometre's radius with a chord error of a centimetre, and
                // one far beyond any grid.
                entities("0\nCIRCLE\n8\nCL\n10\n0\n20\n0\n40\n99999999\n0\nARC\n8\nCL\n10\n0\n20\n0\n40\n1e300\n"),
                entities("0\nLWPOLYLINE\n8\nCL\n90\n999999999\n10\n0\n20\n0\n42\n1e308\n10\n1\n20\n0\n"),
                // Angles of 1e300 degrees: a sweep found by division, not by turns.
                entities("0\nARC\n8\nCL\n10\n0\n20\n0\n40\n1\n50\n-1e300\n51\n1e300\n"),
                b"AutoCAD Binary DXF\r\n\x1a\x00".to_vec(),
            ]
        }
        Target::ControlCsv => vec![
            b"point_id,x,y,grid_e,grid_n\nA,0,0,0,0\nB,1e-300,0,1e7,0\n".to_vec(),
            b"point_id,x,y,grid_e,grid_n\nA,0,0,0,0\nB,5,0,0,5e-324\n".to_vec(),
        ],
        _ => Vec::new(),
    }
}

/// Numbers that have broken parsers and allocators before.
const INTERESTING: &[&str] = &[
    "0",
    "-0",
    "1",
    "-1",
    "0.5",
    "2",
    "3",
    "255",
    "256",
    "65535",
    "65536",
    "1e6",
    "1e7",
    "1e9",
    "1e12",
    "1e15",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "-inf",
    "",
    "\"\"",
    "null",
    "true",
    "[]",
    "{}",
    "4294967296",
    "18446744073709551616",
    "-9223372036854775808",
];

/// One structure-aware mutation: bytes flipped, inserted, deleted or duplicated; a
/// number swapped for an interesting one; a line or a field dropped or repeated; a
/// splice with another corpus entry; the input cut short.
fn mutate(rng: &mut Rng, input: &[u8], corpus: &[Vec<u8>], text: bool) -> Vec<u8> {
    let mut out = input.to_vec();
    let rounds = 1 + rng.below(4);
    for _ in 0..rounds {
        let len = out.len();
        let at = if len == 0 { 0 } else { rng.below(len) };
        match rng.below(if text { 11 } else { 7 }) {
            0 if len > 0 => out[at] ^= 1 << rng.below(8),
            1 => out.insert(at, rng.below(256) as u8),
            2 if len > 0 => {
                let n = (1 + rng.below(16)).min(len - at);
                out.drain(at..at + n);
            }
            3 if len > 0 => {
                let n = (1 + rng.below(64)).min(len - at);
                let chunk = out[at..at + n].to_vec();
                let to = rng.below(out.len() + 1);
                out.splice(to..to, chunk);
            }
            4 if !corpus.is_empty() => {
                let other = &corpus[rng.below(corpus.len())];
                if !other.is_empty() {
                    let from = rng.below(other.len());
                    let n = (1 + rng.below(256)).min(other.len() - from);
                    out.splice(at..at, other[from..from + n].iter().copied());
                }
            }
            5 => out.truncate(at),
            6 if len > 0 => {
                // Overwrite a run with one byte value (a header field, a length).
                let n = (1 + rng.below(8)).min(len - at);
                let b = [0u8, 0xff, 0x7f, 0x80][rng.below(4)];
                out[at..at + n].fill(b);
            }
            7 => replace_number(rng, &mut out),
            8 => line_edit(rng, &mut out),
            9 => {
                let token: &[u8] = [
                    &b","[..],
                    b"\"",
                    b"\n",
                    b"\r\n",
                    b"..",
                    b"/",
                    b"\xef\xbb\xbf",
                    b"\\u0000",
                ][rng.below(8)];
                out.splice(at..at, token.iter().copied());
            }
            _ => {
                let s = INTERESTING[rng.below(INTERESTING.len())];
                out.splice(at..at, s.bytes());
            }
        }
    }
    out
}

/// Replaces one number of the text with an interesting value.
fn replace_number(rng: &mut Rng, out: &mut Vec<u8>) {
    let starts: Vec<usize> = (0..out.len())
        .filter(|&i| {
            (out[i].is_ascii_digit() || out[i] == b'-')
                && (i == 0 || !out[i - 1].is_ascii_alphanumeric() && out[i - 1] != b'.')
        })
        .collect();
    if starts.is_empty() {
        return;
    }
    let start = starts[rng.below(starts.len())];
    let mut end = start + 1;
    while end < out.len() && (out[end].is_ascii_digit() || b".eE+-".contains(&out[end])) {
        end += 1;
    }
    let s = INTERESTING[rng.below(INTERESTING.len())];
    out.splice(start..end, s.bytes());
}

/// Drops, repeats or swaps whole lines.
fn line_edit(rng: &mut Rng, out: &mut Vec<u8>) {
    let mut lines: Vec<Vec<u8>> = out.split(|&b| b == b'\n').map(<[u8]>::to_vec).collect();
    if lines.is_empty() {
        return;
    }
    let i = rng.below(lines.len());
    match rng.below(3) {
        0 => {
            lines.remove(i);
        }
        1 => {
            let copy = lines[i].clone();
            lines.insert(rng.below(lines.len() + 1), copy);
        }
        _ => {
            let j = rng.below(lines.len());
            lines.swap(i, j);
        }
    }
    *out = lines.join(&b'\n');
}

fn budget() -> Duration {
    let seconds: f64 = std::env::var("TIMTAM_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(4.0);
    Duration::from_secs_f64(seconds)
}

fn peak_rss_mib() -> f64 {
    // VmHWM of /proc/self/status, where there is one.
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|v| v.parse::<f64>().ok())
            })
        })
        .map(|kib| kib / 1024.0)
        .unwrap_or(0.0)
}

/// Each target's corpus and mutations run on one of two threads, each with its own
/// scratch copy of the fixture (a run replaces one of its files), so the budget per
/// target is the same as on one thread and the whole takes half as long on two cores.
#[test]
fn every_reader_survives_its_fuzz_budget() {
    let tmp = tempfile::tempdir().unwrap();
    let only: Option<Vec<String>> = std::env::var("TIMTAM_FUZZ_TARGETS")
        .ok()
        .map(|s| s.split(',').map(str::to_string).collect());
    let seed: u64 = std::env::var("TIMTAM_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(15);
    let targets: Vec<(usize, Target)> = Target::ALL
        .into_iter()
        .enumerate()
        .filter(|(_, target)| {
            only.as_ref()
                .is_none_or(|o| o.iter().any(|n| n == target.name()))
        })
        .collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|s| {
        let workers: Vec<_> = (0..2)
            .map(|w| {
                let (targets, next) = (&targets, &next);
                let root = tmp.path().join(format!("worker-{w}"));
                s.spawn(move || {
                    let scratch = Scratch::new(&root).unwrap();
                    loop {
                        let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(&(index, target)) = targets.get(k) else {
                            break;
                        };
                        fuzz_target(&scratch, target, Rng::derive(seed, index as u64));
                    }
                })
            })
            .collect();
        for worker in workers {
            if let Err(panic) = worker.join() {
                std::panic::resume_unwind(panic);
            }
        }
    });
}

/// Runs `target`'s corpus once, then its mutations until the budget is spent.
fn fuzz_target(scratch: &Scratch, target: Target, mut rng: Rng) {
    let failures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/fuzz-failures");
    // The fixture's own file must load: a target that refuses it fuzzes nothing.
    assert_eq!(
        scratch.run(target, scratch.original(target)),
        Outcome::Accepted,
        "{}: the fixture itself is refused",
        target.name()
    );
    let mut corpus: Vec<Vec<u8>> = vec![scratch.original(target).to_vec()];
    if let Ok(entries) = std::fs::read_dir(corpus_dir(target)) {
        let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        corpus.extend(paths.iter().filter_map(|p| std::fs::read(p).ok()));
    }
    corpus.extend(regressions(target));
    let start = Instant::now();
    let (mut runs, mut accepted) = (0u64, 0u64);
    let mut k = 0usize;
    // The corpus itself is run once, then mutations until the budget is spent.
    let seeds = corpus.len();
    while k < seeds || start.elapsed() < budget() {
        let mutated = k >= seeds;
        let input = if !mutated {
            corpus[k].clone()
        } else {
            let base = &corpus[rng.below(corpus.len())];
            mutate(&mut rng, base, &corpus, target.is_text())
        };
        k += 1;
        let result = std::panic::catch_unwind(AssertUnwindSafe(|| scratch.run(target, &input)));
        runs += 1;
        match result {
            Ok(Outcome::Accepted) => {
                accepted += 1;
                // Inputs that load are the interesting ones to mutate further.
                if mutated && corpus.len() < 512 {
                    corpus.push(input);
                }
            }
            Ok(Outcome::Refused(message)) => {
                assert!(
                    !message.contains("NaN") && message.lines().count() == 1,
                    "{}: a message with NaN or several lines: {message}",
                    target.name()
                );
                // A message quotes input cut short, never a whole megabyte.
                assert!(
                    message.len() < 2_000,
                    "{}: a {}-byte message",
                    target.name(),
                    message.len()
                );
            }
            Err(_) => {
                std::fs::create_dir_all(&failures).unwrap();
                let path = failures.join(format!("{}-{runs}", target.name()));
                std::fs::write(&path, &input).unwrap();
                panic!(
                    "{}: panicked on the input saved at {}",
                    target.name(),
                    path.display()
                );
            }
        }
    }
    println!(
        "{:<18} {runs:>7} inputs in {:.1} s ({accepted} accepted), peak RSS {:.0} MiB",
        target.name(),
        start.elapsed().as_secs_f64(),
        peak_rss_mib()
    );
}
