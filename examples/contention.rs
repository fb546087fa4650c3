//! Decision latency at one thread and at the default thread count (every
//! core), on an idle machine and with other processes keeping cores busy.
//!
//! ```text
//! cargo run --release --example contention -- [--decisions N] [--weights ARCP]
//!     [--busy K] [--check]
//! ```
//! Defaults: 2000 decisions per case, `tests/golden/arcp_avg.safetensors`
//! (a small image + motion ARCP with random weights, allowed to decide so
//! that the whole path runs), K = cores - 1 busy-loop processes (at least
//! one). The two predictors decide in turn, one call each, so both see the
//! same machine; the table gives p50 / p99 / max per decision and the
//! default count's p99 and max over those of one thread.
//!
//! `--check` exits 1 on a gross violation only (a shared CI machine is
//! noisy): the default count's p99 more than 3x, or its max more than 10x,
//! one thread's, where the difference is also above 1 ms. The robustness
//! target (at most 1.5x, loaded and idle) is what README reports.

use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use streetcross::crossing::{CrossingPredictor, Decision, Safety};
use streetcross::io::image::decode_file;
use streetcross::scene::tracker::TrackerWindow;
use streetcross::scene::{AgentClass, Detection};

/// Gross-violation bounds of `--check`: the ratios, and an absolute slack
/// the difference must also exceed. The slack is one scheduler time slice
/// (a few ms): with a busy process on the other core, a worker preempted
/// while it holds an item keeps the caller waiting until it runs again, at
/// most the rest of the busy process's slice (seen in CI: p99 3.96 ms
/// against 1.00 ms at one thread). The pool this check guards against
/// waited far longer (p99 37 to 69 ms against 5 to 10 at one thread).
const CHECK_P99_RATIO: f64 = 3.0;
const CHECK_MAX_RATIO: f64 = 10.0;
const CHECK_SLACK: Duration = Duration::from_millis(5);

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--busy-child") {
        busy_child();
    }
    match run(&args) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// The load: spins until the parent closes our stdin (or dies), at most
/// ten minutes.
fn busy_child() -> ! {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = std::sync::Arc::clone(&stop);
    std::thread::spawn(move || {
        let _ = std::io::Read::read(&mut std::io::stdin(), &mut [0u8; 1]);
        flag.store(true, std::sync::atomic::Ordering::Relaxed);
    });
    let give_up = Instant::now() + Duration::from_secs(600);
    let mut x = 0u64;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) && Instant::now() < give_up {
        for _ in 0..10_000 {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
    }
    std::process::exit(0)
}

struct Options {
    decisions: usize,
    weights: String,
    busy: usize,
    check: bool,
}

fn parse(args: &[String]) -> Result<Options, String> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut o = Options {
        decisions: 2000,
        weights: "tests/golden/arcp_avg.safetensors".into(),
        busy: cores.saturating_sub(1).max(1),
        check: false,
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = || it.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--decisions" => {
                o.decisions = value()?.parse().map_err(|e| format!("--decisions: {e}"))?
            }
            "--weights" => o.weights = value()?.clone(),
            "--busy" => o.busy = value()?.parse().map_err(|e| format!("--busy: {e}"))?,
            "--check" => o.check = true,
            other => return Err(format!("unknown argument {other}")),
        }
    }
    if o.decisions < 100 {
        return Err("--decisions must be at least 100 (for a p99)".into());
    }
    Ok(o)
}

/// Latency summary of one case.
struct Summary {
    p50: Duration,
    p99: Duration,
    max: Duration,
}

fn summarise(mut times: Vec<Duration>) -> Summary {
    times.sort_unstable();
    let at = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
    Summary {
        p50: at(0.5),
        p99: at(0.99),
        max: *times.last().expect("at least one decision"),
    }
}

fn ms(d: Duration) -> String {
    format!("{:.3}", d.as_secs_f64() * 1e3)
}

/// A window of walkers that passes every fail-safe check, and its `now`.
fn scene(robot: &CrossingPredictor) -> streetcross::Result<(TrackerWindow, f64)> {
    let mut tracks = robot.tracker(64)?;
    let dt = robot
        .model()
        .tcnn()
        .and_then(|t| t.config().frame_interval)
        .map_or(0.4, f64::from);
    let agents = tracks.n_max().min(8) as u64;
    let mut t = 0.0;
    for frame in 0..tracks.t_obs() {
        t = frame as f64 * dt;
        let seen: Vec<Detection> = (0..agents)
            .map(|id| Detection {
                track_id: id,
                class: AgentClass::Pedestrian,
                x: 6.0 + id as f32 - 0.5 * t as f32,
                y: 1.0 + 0.3 * id as f32,
                v: None,
                yaw: None,
            })
            .collect();
        let report = tracks.push_frame(t, &seen)?;
        assert_eq!(report.over_capacity, 0);
    }
    Ok((tracks, t))
}

fn run(args: &[String]) -> Result<bool, String> {
    let o = parse(args)?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let default_threads = cores.max(2);
    let safety = Safety {
        allow_untrained: true,
        ..Safety::default()
    };
    let load = |threads| {
        CrossingPredictor::load(&o.weights, threads)
            .map(|r| r.with_safety(safety))
            .map_err(|e| e.to_string())
    };
    let mut robots = [load(1)?, load(default_threads)?];
    let image = decode_file("tests/golden/images/scene_rgb.png").map_err(|e| e.to_string())?;
    let (mut tracks, now) = scene(&robots[0]).map_err(|e| e.to_string())?;
    let window = tracks.window().map_err(|e| e.to_string())?.clone();
    let mut decision = Decision::default();
    for robot in &mut robots {
        robot.decide_into(Some(&image), None, &window, now, &mut decision);
        if decision.p_cross().is_none() {
            return Err(format!("the model did not run: {}", decision.verdict));
        }
    }
    println!(
        "machine: {}, {cores} cores; model {}; {} decisions per case, the two thread counts in turn",
        cpu_model(),
        o.weights,
        o.decisions
    );
    println!(
        "load average before: {} (other processes; \"as is\" runs on the machine as it is)",
        load_average()
    );
    println!("case      threads  p50 ms   p99 ms   max ms   p99 / 1T  max / 1T");
    let mut ok = true;
    for loaded in [false, true] {
        let mut children = Vec::new();
        if loaded {
            for _ in 0..o.busy {
                children.push(spawn_busy()?);
            }
            // Let the scheduler see the load before measuring.
            std::thread::sleep(Duration::from_millis(200));
        }
        // Warm-up, then measure.
        let mut times = [Vec::new(), Vec::new()];
        for k in 0..o.decisions + 50 {
            for (r, robot) in robots.iter_mut().enumerate() {
                let started = Instant::now();
                robot.decide_into(Some(&image), None, &window, now, &mut decision);
                let took = started.elapsed();
                if k >= 50 {
                    times[r].push(took);
                }
            }
        }
        for mut child in children {
            // Closing its stdin stops it; wait so that no zombie is left.
            drop(child.stdin.take());
            let _ = child.wait();
        }
        let [one, many] = times.map(summarise);
        let case = if loaded {
            format!("+{} busy", o.busy)
        } else {
            "as is".into()
        };
        let p99_ratio = many.p99.as_secs_f64() / one.p99.as_secs_f64();
        let max_ratio = many.max.as_secs_f64() / one.max.as_secs_f64();
        for (threads, s) in [(1, &one), (default_threads, &many)] {
            let ratios = if threads == 1 {
                String::new()
            } else {
                format!("{p99_ratio:>8.2}  {max_ratio:>8.2}")
            };
            println!(
                "{case:<10}{threads:>5}  {:>8} {:>8} {:>8}  {ratios}",
                ms(s.p50),
                ms(s.p99),
                ms(s.max)
            );
        }
        let gross = |ratio: f64, bound: f64, a: Duration, b: Duration| {
            ratio > bound && a.saturating_sub(b) > CHECK_SLACK
        };
        if gross(p99_ratio, CHECK_P99_RATIO, many.p99, one.p99)
            || gross(max_ratio, CHECK_MAX_RATIO, many.max, one.max)
        {
            eprintln!(
                "{case}: {default_threads} threads are grossly slower than one \
                 (p99 {p99_ratio:.2}x, max {max_ratio:.2}x)"
            );
            ok = false;
        }
    }
    Ok(ok || !o.check)
}

fn spawn_busy() -> Result<Child, String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    Command::new(exe)
        .arg("--busy-child")
        .stdin(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start the load: {e}"))
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}
