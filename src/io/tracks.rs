//! Tracked-agent files in, one [`TrackTable`] out.
//!
//! Four readers share one table type:
//! - [`read_csv`]: the engine's own CSV, header `t,track_id,class,x,y,v,yaw`.
//! - [`read_social_gan`]: ETH/UCY in the Social-GAN split layout
//!   (`frame ped x y`, whitespace separated, every column a float).
//! - [`read_trajnet`]: TrajNet++ ndjson (L-CAS), `track` and `scene` lines.
//! - [`read_dut`]: the DUT pedestrian and vehicle CSVs of one clip.
//!
//! Each `read_*` has a `parse_*` twin taking the text and a `source` name
//! (used in messages, like a path).
//!
//! # Lines
//! Lines end in `\n` or `\r\n`. Blank (all-whitespace) lines are skipped
//! everywhere; line numbers in messages are 1-based physical line numbers of
//! the file, blank lines included. Rows are kept in file order.
//!
//! # Errors
//! A bad row is an error, never a skipped row. Every problem found is
//! collected into one [`Error::Invalid`] whose `what` is the source and
//! whose problems each name the file (the last component of the source) and
//! the line, e.g. `tracks.csv line 7: x is not a number: "abc"`. After
//! [`MAX_PROBLEMS`] problems, the rest are counted in one final
//! `... and N more problems` entry. Checked: column count, unparsable and
//! non-finite numbers, negative, non-integer or out-of-range ids and frames,
//! a missing or wrong CSV header, an empty CSV class, text that is not
//! UTF-8, and an empty file (no non-blank line; a CSV holding only its
//! header is a valid empty table). Failing to read a file is an
//! [`Error::Io`] naming the path.

use std::fmt;
use std::path::Path;

use crate::error::{Error, Result};
use crate::scene::{AgentClass, Detection, TimedDetection};

/// Most problems listed one by one in an error; the rest are counted.
pub const MAX_PROBLEMS: usize = 20;

/// Frame rate of the ETH/UCY Social-GAN files: frame ids step by 10 per
/// annotation, 0.4 s.
pub const SOCIAL_GAN_FPS: f64 = 25.0;

/// Frame rate of TrajNet++ files: one frame is 0.4 s.
pub const TRAJNET_FPS: f64 = 2.5;

/// Video frame rate of the DUT clips.
pub const DUT_FPS: f64 = 23.976;

/// Added to every DUT vehicle id so vehicle tracks never share an id with a
/// pedestrian track; pedestrian ids must therefore be below it.
pub const DUT_VEHICLE_ID_OFFSET: u64 = 1_000_000;

/// The exact header of [`read_csv`] files (whitespace around fields allowed).
pub const CSV_HEADER: [&str; 7] = ["t", "track_id", "class", "x", "y", "v", "yaw"];

const DUT_PED_HEADER: [&str; 7] = ["id", "frame", "label", "x_est", "y_est", "vx_est", "vy_est"];
const DUT_VEH_HEADER: [&str; 7] = [
    "id", "frame", "label", "x_est", "y_est", "psi_est", "vel_est",
];

/// Largest id or frame accepted from a float column: beyond 2^53 a float no
/// longer holds every integer.
const MAX_EXACT_FLOAT_INT: f64 = 9_007_199_254_740_992.0;

/// All rows of a file, in file order, with where they came from.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrackTable {
    /// The path or name the rows were read from.
    pub source: String,
    /// Every row, in file order: a time and what was detected then.
    pub rows: Vec<TimedDetection>,
}

impl TrackTable {
    /// The distinct times of the rows, ascending.
    pub fn times(&self) -> Vec<f64> {
        let mut t: Vec<f64> = self.rows.iter().map(|r| r.t).collect();
        t.sort_by(f64::total_cmp);
        t.dedup();
        t
    }

    /// The last `count` distinct row times at or before `at` (all times
    /// without `at`), ascending: the observed frames of a prediction made
    /// then. Fails when fewer than two remain, since a velocity needs two.
    pub fn frames_up_to(&self, at: Option<f64>, count: usize) -> Result<Vec<f64>> {
        let mut times = self.times();
        times.retain(|&t| at.is_none_or(|a| t <= a));
        if times.len() < 2 {
            return Err(Error::invalid(
                &self.source,
                "needs at least two frames at or before --at",
            ));
        }
        Ok(times.split_off(times.len().saturating_sub(count)))
    }

    /// The distinct track ids, ascending.
    pub fn track_ids(&self) -> Vec<u64> {
        let mut ids: Vec<u64> = self.rows.iter().map(|r| r.detection.track_id).collect();
        ids.sort_unstable();
        ids.dedup();
        ids
    }

    /// The table in the [`read_csv`] format, header included; floats are
    /// written in their shortest exact form, so [`parse_csv`] gives back an
    /// equal table.
    pub fn to_csv(&self) -> String {
        let mut out = CSV_HEADER.join(",");
        out.push('\n');
        for TimedDetection { t, detection: r } in &self.rows {
            let opt = |v: Option<f32>| v.map(|v| v.to_string()).unwrap_or_default();
            out.push_str(&format!(
                "{},{},{},{},{},{},{}\n",
                t,
                r.track_id,
                r.class,
                r.x,
                r.y,
                opt(r.v),
                opt(r.yaw)
            ));
        }
        out
    }
}

/// One TrajNet++ scene: a primary pedestrian over a span of frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajnetScene {
    /// Scene id (`id`).
    pub id: u64,
    /// Primary pedestrian's track id (`p`).
    pub primary: u64,
    /// First frame (`s`), inclusive.
    pub start: u64,
    /// Last frame (`e`), inclusive.
    pub end: u64,
    /// Annotated frames per second (`fps`), when the line gives it.
    pub fps: Option<f64>,
}

/// The most common difference between consecutive distinct values of
/// `frames` (any order, repeats allowed): a file's frame step. Ties go to
/// the smaller difference; `None` with fewer than two distinct frames.
pub fn most_common_step(frames: impl IntoIterator<Item = u64>) -> Option<u64> {
    let mut f: Vec<u64> = frames.into_iter().collect();
    f.sort_unstable();
    f.dedup();
    let mut diffs: Vec<u64> = f.windows(2).map(|w| w[1] - w[0]).collect();
    diffs.sort_unstable();
    let mut best: Option<(usize, u64)> = None;
    for run in diffs.chunk_by(|a, b| a == b) {
        if best.is_none_or(|(n, _)| run.len() > n) {
            best = Some((run.len(), run[0]));
        }
    }
    best.map(|(_, d)| d)
}

/// Reads a [`read_csv`]-format file; see [`parse_csv`].
pub fn read_csv(path: &Path) -> Result<TrackTable> {
    let (text, source) = read_text(path)?;
    parse_csv(&text, &source)
}

/// Parses the engine's CSV: the header `t,track_id,class,x,y,v,yaw` on the
/// first non-blank line, then one row per line. `t` is a finite float,
/// `track_id` a non-negative integer (`1.0` is refused), `class` a
/// non-empty label ([`AgentClass::parse`]), `x`/`y` finite floats, `v` and
/// `yaw` finite floats or empty for unknown. Whitespace around fields is
/// ignored.
pub fn parse_csv(text: &str, source: &str) -> Result<TrackTable> {
    let mut rep = Report::new(source);
    let mut rows = Vec::new();
    let mut lines = nonblank_lines(text);
    match lines.next() {
        None => rep.file("file is empty: no header `t,track_id,class,x,y,v,yaw`"),
        Some((n, header)) => check_header(&mut rep, n, header, &CSV_HEADER),
    }
    for (n, line) in lines {
        let Some(f) = columns(&mut rep, n, line, ',', 7) else {
            continue;
        };
        let t = rep.float(n, "t", f[0]);
        let track_id = rep.int(n, "track_id", f[1]);
        let class = AgentClass::parse(f[2]);
        if class.is_none() {
            rep.line(n, "class is empty");
        }
        let x = rep.float32(n, "x", f[3]);
        let y = rep.float32(n, "y", f[4]);
        let v = rep.opt_float32(n, "v", f[5]);
        let yaw = rep.opt_float32(n, "yaw", f[6]);
        if let (Some(t), Some(track_id), Some(class), Some(x), Some(y), Some(v), Some(yaw)) =
            (t, track_id, class, x, y, v, yaw)
        {
            rows.push(TimedDetection {
                t,
                detection: Detection {
                    track_id,
                    class,
                    x,
                    y,
                    v,
                    yaw,
                },
            });
        }
    }
    rep.finish(rows)
}

/// Reads an ETH/UCY Social-GAN split file; see [`parse_social_gan`].
pub fn read_social_gan(path: &Path, frames_per_second: f64) -> Result<TrackTable> {
    let (text, source) = read_text(path)?;
    parse_social_gan(&text, &source, frames_per_second)
}

/// Parses ETH/UCY in the Social-GAN split format: `frame ped x y` per line,
/// separated by any whitespace, no header. Every column is parsed as a
/// float: the frame is `780` in some files and `780.0` in others, the
/// pedestrian id `1.0`. Frame and id must be non-negative whole numbers (at
/// most 2^53); `t = frame / frames_per_second` ([`SOCIAL_GAN_FPS`] for the
/// ETH/UCY files). Every row is a [`AgentClass::Pedestrian`] with unknown
/// `v` and `yaw`.
pub fn parse_social_gan(text: &str, source: &str, frames_per_second: f64) -> Result<TrackTable> {
    if !(frames_per_second.is_finite() && frames_per_second > 0.0) {
        return Err(Error::invalid(
            source,
            format!("frames_per_second must be finite and > 0, got {frames_per_second}"),
        ));
    }
    let mut rep = Report::new(source);
    let mut rows = Vec::new();
    let mut any = false;
    for (n, line) in nonblank_lines(text) {
        any = true;
        let Some(f) = columns(&mut rep, n, line, ' ', 4) else {
            continue;
        };
        let frame = rep.float_int(n, "frame", f[0]);
        let track_id = rep.float_int(n, "pedestrian id", f[1]);
        let x = rep.float32(n, "x", f[2]);
        let y = rep.float32(n, "y", f[3]);
        if let (Some(frame), Some(track_id), Some(x), Some(y)) = (frame, track_id, x, y) {
            rows.push(TimedDetection {
                t: frame as f64 / frames_per_second,
                detection: Detection {
                    track_id,
                    class: AgentClass::Pedestrian,
                    x,
                    y,
                    v: None,
                    yaw: None,
                },
            });
        }
    }
    if !any {
        rep.file("file is empty: no rows");
    }
    rep.finish(rows)
}

/// Reads a TrajNet++ ndjson file; see [`parse_trajnet`].
pub fn read_trajnet(path: &Path) -> Result<(TrackTable, Vec<TrajnetScene>)> {
    let (text, source) = read_text(path)?;
    parse_trajnet(&text, &source)
}

/// Parses TrajNet++ ndjson: each non-blank line is one JSON object with a
/// single key, `track` (`{"f", "p", "x", "y"}`) or `scene`
/// (`{"id", "p", "s", "e", ...}`). Tracks become rows in file order with
/// `t = f / 2.5` ([`TRAJNET_FPS`]), class [`AgentClass::Pedestrian`],
/// unknown `v` and `yaw`; scenes are returned separately, in file order.
/// `f`, `p`, `id`, `s`, `e` must be non-negative JSON integers, `x`/`y`
/// finite numbers, and `s <= e`; a scene's optional `fps` must be a
/// number > 0 and is kept. Other fields (`tag`, ...) are ignored. The
/// times use 2.5 fps whatever the scenes say: callers that honour a
/// scene's `fps` and frame step work from the frame numbers
/// (`t * 2.5`, exact).
pub fn parse_trajnet(text: &str, source: &str) -> Result<(TrackTable, Vec<TrajnetScene>)> {
    let mut rep = Report::new(source);
    let mut rows = Vec::new();
    let mut scenes = Vec::new();
    let mut any = false;
    for (n, line) in nonblank_lines(text) {
        any = true;
        let value: serde_json::Value = match serde_json::from_str(line) {
            Ok(v) => v,
            Err(e) => {
                rep.line(n, format!("not valid JSON: {e}"));
                continue;
            }
        };
        let obj = value.as_object().filter(|o| o.len() == 1);
        match obj.and_then(|o| o.iter().next()) {
            Some((key, body)) if key == "track" => {
                let f = json_int(&mut rep, n, "track", body, "f");
                let p = json_int(&mut rep, n, "track", body, "p");
                let x = json_f32(&mut rep, n, "track", body, "x");
                let y = json_f32(&mut rep, n, "track", body, "y");
                if let (Some(f), Some(p), Some(x), Some(y)) = (f, p, x, y) {
                    rows.push(TimedDetection {
                        t: f as f64 / TRAJNET_FPS,
                        detection: Detection {
                            track_id: p,
                            class: AgentClass::Pedestrian,
                            x,
                            y,
                            v: None,
                            yaw: None,
                        },
                    });
                }
            }
            Some((key, body)) if key == "scene" => {
                let id = json_int(&mut rep, n, "scene", body, "id");
                let p = json_int(&mut rep, n, "scene", body, "p");
                let s = json_int(&mut rep, n, "scene", body, "s");
                let e = json_int(&mut rep, n, "scene", body, "e");
                let fps = match body.get("fps") {
                    None => Some(None),
                    Some(v) => match v.as_f64() {
                        Some(f) if f.is_finite() && f > 0.0 => Some(Some(f)),
                        _ => {
                            rep.line(n, format!("scene fps must be a number > 0, got {v}"));
                            None
                        }
                    },
                };
                if let (Some(id), Some(primary), Some(start), Some(end), Some(fps)) =
                    (id, p, s, e, fps)
                {
                    if start > end {
                        rep.line(
                            n,
                            format!("scene starts after it ends: s = {start} > e = {end}"),
                        );
                    } else {
                        scenes.push(TrajnetScene {
                            id,
                            primary,
                            start,
                            end,
                            fps,
                        });
                    }
                }
            }
            _ => rep.line(
                n,
                "expected an object with the single key \"track\" or \"scene\"",
            ),
        }
    }
    if !any {
        rep.file("file is empty: no lines");
    }
    let table = rep.finish(rows)?;
    Ok((table, scenes))
}

/// Reads one DUT clip, its pedestrian and its vehicle CSV; see
/// [`parse_dut`]. The table's source is `"<ped path> + <veh path>"`.
pub fn read_dut(ped_csv: &Path, veh_csv: &Path) -> Result<TrackTable> {
    let (ped_text, ped_source) = read_text(ped_csv)?;
    let (veh_text, veh_source) = read_text(veh_csv)?;
    parse_dut(&ped_text, &ped_source, &veh_text, &veh_source)
}

/// Parses one DUT clip: pedestrians `id,frame,label,x_est,y_est,vx_est,vy_est`
/// (`v = |(vx, vy)|`, `yaw = atan2(vy, vx)`) and vehicles
/// `id,frame,label,x_est,y_est,psi_est,vel_est` (`v = vel_est`,
/// `yaw = psi_est`), each with its exact header. `t = frame / 23.976`
/// ([`DUT_FPS`]); the class comes from `label` ([`AgentClass::parse`]:
/// `ped`, `veh`). Vehicle ids get [`DUT_VEHICLE_ID_OFFSET`] (1,000,000)
/// added, so pedestrian ids must be below it. Rows: all pedestrian rows in
/// file order, then all vehicle rows in file order. Problems of both files
/// are reported together; `what` is `"<ped source> + <veh source>"`.
pub fn parse_dut(
    ped_text: &str,
    ped_source: &str,
    veh_text: &str,
    veh_source: &str,
) -> Result<TrackTable> {
    let source = format!("{ped_source} + {veh_source}");
    let mut rep = Report::new(&source);
    let mut rows = Vec::new();
    for (vehicles, text, file) in [(false, ped_text, ped_source), (true, veh_text, veh_source)] {
        rep.set_file(file);
        let header = if vehicles {
            &DUT_VEH_HEADER
        } else {
            &DUT_PED_HEADER
        };
        let mut lines = nonblank_lines(text);
        match lines.next() {
            None => rep.file(format!("file is empty: no header `{}`", header.join(","))),
            Some((n, line)) => check_header(&mut rep, n, line, header),
        }
        for (n, line) in lines {
            let Some(f) = columns(&mut rep, n, line, ',', 7) else {
                continue;
            };
            let id = rep.int(n, "id", f[0]);
            let frame = rep.int(n, "frame", f[1]);
            let class = AgentClass::parse(f[2]);
            if class.is_none() {
                rep.line(n, "label is empty");
            }
            let x = rep.float32(n, "x_est", f[3]);
            let y = rep.float32(n, "y_est", f[4]);
            let (v, yaw) = if vehicles {
                let yaw = rep.float32(n, "psi_est", f[5]);
                (rep.float32(n, "vel_est", f[6]), yaw)
            } else {
                let vx = rep.float(n, "vx_est", f[5]);
                let vy = rep.float(n, "vy_est", f[6]);
                match (vx, vy) {
                    (Some(vx), Some(vy)) => (
                        rep.finite32(n, "speed |(vx_est, vy_est)|", vx.hypot(vy)),
                        Some(vy.atan2(vx) as f32),
                    ),
                    _ => (None, None),
                }
            };
            let track_id = id.and_then(|id| {
                if vehicles {
                    let shifted = id.checked_add(DUT_VEHICLE_ID_OFFSET);
                    if shifted.is_none() {
                        rep.line(
                            n,
                            format!("id {id} is too large to offset by {DUT_VEHICLE_ID_OFFSET}"),
                        );
                    }
                    shifted
                } else if id >= DUT_VEHICLE_ID_OFFSET {
                    rep.line(
                        n,
                        format!(
                            "pedestrian id {id} is not below {DUT_VEHICLE_ID_OFFSET}, \
                             the offset that keeps vehicle ids apart"
                        ),
                    );
                    None
                } else {
                    Some(id)
                }
            });
            if let (
                Some(track_id),
                Some(frame),
                Some(class),
                Some(x),
                Some(y),
                Some(v),
                Some(yaw),
            ) = (track_id, frame, class, x, y, v, yaw)
            {
                rows.push(TimedDetection {
                    t: frame as f64 / DUT_FPS,
                    detection: Detection {
                        track_id,
                        class,
                        x,
                        y,
                        v: Some(v),
                        yaw: Some(yaw),
                    },
                });
            }
        }
    }
    rep.finish(rows)
}

/// Reads `path` as UTF-8 text; returns the text and the path as a source name.
fn read_text(path: &Path) -> Result<(String, String)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let source = path.display().to_string();
    match String::from_utf8(bytes) {
        Ok(text) => Ok((text, source)),
        Err(e) => {
            let at = e.utf8_error().valid_up_to();
            let line = e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count() + 1;
            let problem = format!(
                "{} line {line}: not UTF-8 text (byte offset {at})",
                file_name(&source)
            );
            Err(Error::invalid(source, problem))
        }
    }
}

/// The non-blank lines of `text` with their 1-based line numbers, `\r`
/// stripped, a leading byte-order mark removed.
fn nonblank_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .filter(|(_, l)| !l.trim().is_empty())
}

/// Splits a line into exactly `want` trimmed fields: on `sep`, or on runs of
/// any whitespace when `sep` is `' '`. Records a problem and returns `None`
/// for another count.
fn columns<'a>(
    rep: &mut Report,
    n: usize,
    line: &'a str,
    sep: char,
    want: usize,
) -> Option<Vec<&'a str>> {
    let fields: Vec<&str> = if sep == ' ' {
        line.split_whitespace().collect()
    } else {
        line.split(sep).map(str::trim).collect()
    };
    if fields.len() == want {
        Some(fields)
    } else {
        rep.line(
            n,
            format!("expected {want} columns, found {}", fields.len()),
        );
        None
    }
}

/// Checks a CSV header line against `want`, field by field after trimming.
fn check_header(rep: &mut Report, n: usize, line: &str, want: &[&str]) {
    let got: Vec<&str> = line.split(',').map(str::trim).collect();
    if got == want {
        return;
    }
    let want = want.join(",");
    if got.first().is_some_and(|f| f.parse::<f64>().is_ok()) {
        rep.line(n, format!("missing header `{want}`: found a data row"));
    } else {
        rep.line(
            n,
            format!("wrong header: expected `{want}`, found `{}`", line.trim()),
        );
    }
}

/// A required non-negative JSON integer field of a TrajNet++ object.
fn json_int(
    rep: &mut Report,
    n: usize,
    kind: &str,
    body: &serde_json::Value,
    key: &str,
) -> Option<u64> {
    match body.get(key) {
        None => rep.line(n, format!("{kind} has no \"{key}\"")),
        Some(v) => match v.as_u64() {
            Some(i) => return Some(i),
            None if v.as_i64().is_some() => rep.line(n, format!("{kind} {key} is negative: {v}")),
            None if v.is_number() => {
                rep.line(n, format!("{kind} {key} is not an integer: {v}"));
            }
            None => rep.line(n, format!("{kind} {key} is not a number: {v}")),
        },
    }
    None
}

/// A required finite JSON number field of a TrajNet++ object, as f32.
fn json_f32(
    rep: &mut Report,
    n: usize,
    kind: &str,
    body: &serde_json::Value,
    key: &str,
) -> Option<f32> {
    match body.get(key) {
        None => {
            rep.line(n, format!("{kind} has no \"{key}\""));
            None
        }
        Some(v) => match v.as_f64() {
            Some(x) => rep.finite32(n, &format!("{kind} {key}"), x),
            None => {
                rep.line(n, format!("{kind} {key} is not a number: {v}"));
                None
            }
        },
    }
}

/// The last path component of a source name, for messages.
fn file_name(source: &str) -> &str {
    Path::new(source)
        .file_name()
        .and_then(|f| f.to_str())
        .unwrap_or(source)
}

/// Collects problems of one parse, each prefixed `<file> line <n>:`, at most
/// [`MAX_PROBLEMS`] listed.
struct Report {
    what: String,
    file: String,
    list: Vec<String>,
    more: usize,
}

impl Report {
    fn new(source: &str) -> Self {
        Report {
            what: source.to_owned(),
            file: file_name(source).to_owned(),
            list: Vec::new(),
            more: 0,
        }
    }

    /// Names the file following problems are in.
    fn set_file(&mut self, source: &str) {
        self.file = file_name(source).to_owned();
    }

    fn push(&mut self, problem: String) {
        if self.list.len() < MAX_PROBLEMS {
            self.list.push(problem);
        } else {
            self.more += 1;
        }
    }

    /// A problem of line `n`.
    fn line(&mut self, n: usize, msg: impl fmt::Display) {
        let p = format!("{} line {n}: {msg}", self.file);
        self.push(p);
    }

    /// A problem of the whole file.
    fn file(&mut self, msg: impl fmt::Display) {
        let p = format!("{}: {msg}", self.file);
        self.push(p);
    }

    /// A finite f64.
    fn float(&mut self, n: usize, name: &str, s: &str) -> Option<f64> {
        match s.parse::<f64>() {
            Err(_) => {
                self.line(n, format!("{name} is not a number: {s:?}"));
                None
            }
            Ok(v) if !v.is_finite() => {
                self.line(n, format!("{name} is not finite: {s:?}"));
                None
            }
            Ok(v) => Some(v),
        }
    }

    /// A finite f32, parsed directly (one rounding).
    fn float32(&mut self, n: usize, name: &str, s: &str) -> Option<f32> {
        match s.parse::<f32>() {
            Err(_) => {
                self.line(n, format!("{name} is not a number: {s:?}"));
                None
            }
            Ok(v) if !v.is_finite() => {
                self.line(n, format!("{name} is not finite as f32: {s:?}"));
                None
            }
            Ok(v) => Some(v),
        }
    }

    /// Empty for `None`, else a finite f32; the outer `None` means a problem.
    fn opt_float32(&mut self, n: usize, name: &str, s: &str) -> Option<Option<f32>> {
        if s.is_empty() {
            Some(None)
        } else {
            self.float32(n, name, s).map(Some)
        }
    }

    /// A computed value that must be finite as f32.
    fn finite32(&mut self, n: usize, name: &str, v: f64) -> Option<f32> {
        let v32 = v as f32;
        if v32.is_finite() {
            Some(v32)
        } else {
            self.line(n, format!("{name} is not finite as f32: {v:e}"));
            None
        }
    }

    /// A non-negative integer written as an integer (`1.0` is refused).
    fn int(&mut self, n: usize, name: &str, s: &str) -> Option<u64> {
        use std::num::IntErrorKind;
        match s.parse::<u64>() {
            Ok(v) => return Some(v),
            Err(e) if *e.kind() == IntErrorKind::PosOverflow => {
                self.line(n, format!("{name} is out of range: {s:?}"));
            }
            Err(_) if s.parse::<i128>().is_ok() => {
                self.line(n, format!("{name} is negative: {s:?}"));
            }
            Err(_) => match s.parse::<f64>() {
                Ok(v) if v.is_finite() => {
                    self.line(n, format!("{name} is not an integer: {s:?}"));
                }
                Ok(_) => self.line(n, format!("{name} is not finite: {s:?}")),
                Err(_) => self.line(n, format!("{name} is not a number: {s:?}")),
            },
        }
        None
    }

    /// A non-negative whole number written as a float (`780`, `780.0`).
    fn float_int(&mut self, n: usize, name: &str, s: &str) -> Option<u64> {
        let v = self.float(n, name, s)?;
        if v < 0.0 {
            self.line(n, format!("{name} is negative: {s:?}"));
        } else if v.fract() != 0.0 {
            self.line(n, format!("{name} is not a whole number: {s:?}"));
        } else if v > MAX_EXACT_FLOAT_INT {
            self.line(n, format!("{name} is out of range (above 2^53): {s:?}"));
        } else {
            return Some(v as u64);
        }
        None
    }

    /// The table, or every problem as one [`Error::Invalid`].
    fn finish(self, rows: Vec<TimedDetection>) -> Result<TrackTable> {
        if self.list.is_empty() {
            return Ok(TrackTable {
                source: self.what,
                rows,
            });
        }
        let mut problems = self.list;
        if self.more > 0 {
            problems.push(format!("... and {} more problems", self.more));
        }
        Err(Error::Invalid {
            what: self.what,
            problems,
        })
    }
}
