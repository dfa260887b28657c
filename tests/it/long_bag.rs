//! Hour-long bags in bounded memory (issue 12 item 5): a generated 30-minute bag (10 Hz camera,
//! 32x24, colour; `canopy-synth`) ingested and canonicalized (`pipelines/long-bag.toml`, 64
//! points) by the stage binaries as child processes. Each child's peak resident set (the
//! kernel's `ru_maxrss` of that child alone, from `wait4` in a small launcher process) must stay under the figure measured
//! when streaming landed plus 25%; the code before it held whole episodes (several copies) and
//! peaked at 120-169 MB (ingest) and 313-333 MB (canon) on this bag (README "Long bags").

use std::path::Path;
use std::process::{Command, Stdio};

use crate::support::{repo, temp_dir};

/// The bag: 1800 s at 10 Hz, seed 0. Frames kept at 10 Hz ticks (the deterministic generator's
/// camera jitter leaves 3,488 ticks without a frame; the last frame has no action).
const DURATION_S: &str = "1800";
const FRAMES: u64 = 14_513;

/// Peak RSS bounds (KiB): the README's figures (AMD EPYC, 2 cores) 72,056 (ingest) and 62,176
/// (canon), plus 25%.
const INGEST_PEAK_KIB: u64 = 72_056 * 5 / 4;
const CANON_PEAK_KIB: u64 = 62_176 * 5 / 4;

#[repr(C)]
#[derive(Default)]
struct Rusage {
    utime: [i64; 2],
    stime: [i64; 2],
    maxrss: i64,
    rest: [i64; 13],
}

unsafe extern "C" {
    /// POSIX `wait4` (glibc / musl): the child's exit status and its own resource usage.
    fn wait4(pid: i32, status: *mut i32, options: i32, rusage: *mut Rusage) -> i32;
}

/// Environment of [`peak_rss_launcher`]: the command (a JSON array) and where to write
/// "EXIT_CODE PEAK_KIB".
const LAUNCH_CMD: &str = "CANOPY_IT_PEAK_RSS_CMD";
const LAUNCH_OUT: &str = "CANOPY_IT_PEAK_RSS_OUT";

/// Runs `args` (program first) to its end: (exit code, peak RSS in KiB, stderr). The stage is
/// started by a fresh, small process ([`peak_rss_launcher`], this test binary run again): a
/// process spawned straight from the test process would carry the test process's high-water
/// mark into its `ru_maxrss` (the kernel keeps the old image's peak across `exec`).
fn run_measured(args: &[String], dir: &Path, name: &str) -> (i32, u64, String) {
    let log = dir.join(format!("{name}.log"));
    let out = dir.join(format!("{name}.rss"));
    let status = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "long_bag::peak_rss_launcher", "--ignored"])
        .args(["--test-threads=1", "--quiet"])
        .env(LAUNCH_CMD, serde_json::to_string(args).unwrap())
        .env(LAUNCH_OUT, &out)
        .stdout(Stdio::null())
        .stderr(Stdio::from(std::fs::File::create(&log).unwrap()))
        .status()
        .unwrap();
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(status.success(), "launcher: {text}");
    let result = std::fs::read_to_string(&out).unwrap();
    let mut it = result.split_whitespace().map(|v| v.parse::<i64>().unwrap());
    let (code, kib) = (it.next().unwrap(), it.next().unwrap());
    (
        i32::try_from(code).unwrap(),
        u64::try_from(kib).unwrap(),
        text,
    )
}

/// Not a test of its own: [`run_measured`] runs this binary with this one selected to start a
/// stage and report that child's exit code and `ru_maxrss` (`wait4`).
#[test]
#[ignore = "the launcher of a_30_minute_bag_ingests_and_canonicalizes_in_bounded_memory"]
// `wait4` reaps the child (std's `wait` cannot report its resource usage).
#[allow(clippy::zombie_processes)]
fn peak_rss_launcher() {
    // Run by hand (`--ignored`) it has nothing to launch.
    let Ok(cmd) = std::env::var(LAUNCH_CMD) else {
        return;
    };
    let args: Vec<String> = serde_json::from_str(&cmd).unwrap();
    let child = Command::new(&args[0])
        .args(&args[1..])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let pid = i32::try_from(child.id()).unwrap();
    let mut status = 0i32;
    let mut usage = Rusage::default();
    // SAFETY: `status` and `usage` are valid for writes and `Rusage` has the layout of Linux's
    // `struct rusage` on 64-bit targets (2 timevals, 14 longs). `child` is not waited on again.
    let got = unsafe { wait4(pid, &mut status, 0, &mut usage) };
    assert_eq!(got, pid, "wait4 failed");
    let code = if status & 0x7f == 0 {
        (status >> 8) & 0xff
    } else {
        -1
    };
    std::fs::write(
        std::env::var(LAUNCH_OUT).unwrap(),
        format!("{code} {}", usage.maxrss),
    )
    .unwrap();
}

fn total_frames(dataset: &Path) -> u64 {
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dataset.join("meta/info.json")).unwrap()).unwrap();
    info["total_frames"].as_u64().unwrap()
}

#[test]
fn a_30_minute_bag_ingests_and_canonicalizes_in_bounded_memory() {
    let dir = temp_dir("long_bag", "30min");
    let bags = dir.join("bags");
    let synth = Command::new(env!("CARGO_BIN_EXE_canopy-synth"))
        .args(["--format", "mcap", "--episodes", "1", "--seed", "0"])
        .args(["--width", "32", "--height", "24", "--camera-hz", "10"])
        .args(["--duration-s", DURATION_S, "--quiet", "-o"])
        .arg(&bags)
        .status()
        .unwrap();
    assert!(synth.success());
    let pipeline = repo("pipelines/long-bag.toml");

    let s = |p: &Path| p.to_string_lossy().into_owned();
    let clouds = dir.join("clouds");
    let ingest = [env!("CARGO_BIN_EXE_canopy-ingest"), "-p"].map(String::from);
    let mut args = ingest.to_vec();
    args.extend([
        s(&pipeline),
        "-o".into(),
        s(&clouds),
        "-q".into(),
        "-j".into(),
        "1".into(),
    ]);
    args.push(s(&bags));
    let (code, ingest_kib, log) = run_measured(&args, &dir, "ingest");
    assert_eq!(code, 0, "{log}");
    assert_eq!(total_frames(&clouds), FRAMES, "{log}");

    let canonical = dir.join("canonical");
    let mut args = vec![env!("CARGO_BIN_EXE_canopy-canon").to_string(), "-p".into()];
    args.extend([
        s(&pipeline),
        "-o".into(),
        s(&canonical),
        "-q".into(),
        s(&clouds),
    ]);
    let (code, canon_kib, log) = run_measured(&args, &dir, "canon");
    assert_eq!(code, 0, "{log}");
    assert_eq!(total_frames(&canonical), FRAMES, "{log}");
    eprintln!("peak RSS: ingest {ingest_kib} KiB, canon {canon_kib} KiB");

    // The episode is stored as the streaming wrote it: row groups of `rows_per_group` rows.
    for ds in [&clouds, &canonical] {
        let file = ds.join("data/chunk-000/file-000.parquet");
        let (meta, schema) = canopy::dataset::pq::read_metadata(&file).unwrap();
        let k = canopy::dataset::rows_per_group(&schema) as u64;
        assert_eq!(
            meta.num_row_groups() as u64,
            FRAMES.div_ceil(k),
            "{}",
            file.display()
        );
    }
    assert!(ingest_kib < INGEST_PEAK_KIB, "ingest peak {ingest_kib} KiB");
    assert!(canon_kib < CANON_PEAK_KIB, "canon peak {canon_kib} KiB");
    let _ = std::fs::remove_dir_all(&dir);
}
