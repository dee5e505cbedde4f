//! Training metrics: every scalar goes to `metrics.csv` (long format, for our own plots and
//! the ablation summary) and to a TensorBoard event file written by hand (TFRecord framing
//! around hand-encoded protobuf `Event`s, so no protobuf codegen is needed).

use std::collections::BTreeMap;
use std::error::Error;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use plotters::coord::ranged1d::AsRangedCoord;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde_json::json;

/// File name of the scalar log inside a run directory.
pub const CSV_NAME: &str = "metrics.csv";
const CSV_HEADER: &str = "step,wall_time,name,value";
const EVENTS_PREFIX: &str = "events.out.tfevents.";
const EVENTS_SUFFIX: &str = ".d2ah";

/// Points of the common frame grid that `plot_runs` resamples every seed onto.
const GRID_POINTS: usize = 50;
/// Share of a run's last values that counts as its final score in `summarize_runs`.
const TAIL_FRACTION: f64 = 0.1;

const FONT: &str = "sans-serif";
const PANEL: (u32, u32) = (760, 440);
const RUNS_PLOT: (u32, u32) = (1000, 620);
/// Tableau-10 colours: distinct for the few groups of an ablation.
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{path}:{line}: {msg}")]
    Parse {
        path: PathBuf,
        line: usize,
        msg: String,
    },
    #[error("scalar name {0:?} is empty or holds a comma, quote or line break")]
    BadName(String),
    #[error("plotting {path}: {msg}")]
    Plot { path: PathBuf, msg: String },
    #[error("no run has data for {0:?}")]
    NoData(String),
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> MetricsError + '_ {
    move |source| MetricsError::Io {
        path: path.to_owned(),
        source,
    }
}

fn plot_err(path: &Path, e: impl ToString) -> MetricsError {
    MetricsError::Plot {
        path: path.to_owned(),
        msg: e.to_string(),
    }
}

/// Scalar log of one run: `metrics.csv` plus a TensorBoard event file, both flushed after
/// every `log` call so that a crash loses nothing already logged.
#[derive(Debug)]
pub struct Metrics {
    csv: BufWriter<File>,
    csv_path: PathBuf,
    events: BufWriter<File>,
    events_path: PathBuf,
}

impl Metrics {
    /// Opens the logs in `run_dir` (created if missing). A fresh run (`resume == false`)
    /// starts both logs over; a resumed one appends to `metrics.csv` and adds a new event
    /// file, which TensorBoard merges with the earlier ones.
    pub fn create(run_dir: &Path, resume: bool) -> Result<Metrics, MetricsError> {
        fs::create_dir_all(run_dir).map_err(io_err(run_dir))?;
        let csv_path = run_dir.join(CSV_NAME);
        let csv = open_csv(&csv_path, resume)?;
        if !resume {
            remove_event_files(run_dir)?;
        }
        let wall_time = unix_now();
        let events_path = run_dir.join(format!(
            "{EVENTS_PREFIX}{}{EVENTS_SUFFIX}",
            wall_time as u64
        ));
        // Append: a resume within the same second must not clobber the earlier file.
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&events_path)
            .map_err(io_err(&events_path))?;
        let mut metrics = Metrics {
            csv: BufWriter::new(csv),
            csv_path,
            events: BufWriter::new(file),
            events_path,
        };
        metrics.write_event(&file_version_event(wall_time))?;
        Ok(metrics)
    }

    /// Appends one row per scalar at `step` (global frames) and one TensorBoard event.
    pub fn log(&mut self, step: u64, scalars: &[(&str, f64)]) -> Result<(), MetricsError> {
        if let Some((bad, _)) = scalars.iter().find(|(name, _)| !valid_name(name)) {
            return Err(MetricsError::BadName((*bad).to_owned()));
        }
        if scalars.is_empty() {
            return Ok(());
        }
        let wall_time = unix_now();
        let csv_path = &self.csv_path;
        for (name, value) in scalars {
            // `{:?}` is f64's shortest round-trip form, with exponents for huge or tiny values.
            writeln!(self.csv, "{step},{wall_time:.3},{name},{value:?}")
                .map_err(io_err(csv_path))?;
        }
        self.csv.flush().map_err(io_err(csv_path))?;
        self.write_event(&scalars_event(wall_time, step, scalars))
    }

    /// The TensorBoard event file this logger writes.
    pub fn events_path(&self) -> &Path {
        &self.events_path
    }

    fn write_event(&mut self, event: &[u8]) -> Result<(), MetricsError> {
        write_record(&mut self.events, event)
            .and_then(|()| self.events.flush())
            .map_err(io_err(&self.events_path))
    }
}

fn open_csv(path: &Path, resume: bool) -> Result<File, MetricsError> {
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(!resume)
        .open(path)
        .map_err(io_err(path))?;
    let mut text = Vec::new();
    file.read_to_end(&mut text).map_err(io_err(path))?;
    // A crash can cut the last row short: drop it so appended rows start on a fresh line.
    let keep = text.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    if keep > 0 && !text.starts_with(format!("{CSV_HEADER}\n").as_bytes()) {
        return Err(MetricsError::Parse {
            path: path.to_owned(),
            line: 1,
            msg: format!("expected header {CSV_HEADER:?}; not appending to another format"),
        });
    }
    file.set_len(keep as u64).map_err(io_err(path))?;
    file.seek(SeekFrom::End(0)).map_err(io_err(path))?;
    if keep == 0 {
        writeln!(file, "{CSV_HEADER}").map_err(io_err(path))?;
    }
    Ok(file)
}

fn remove_event_files(run_dir: &Path) -> Result<(), MetricsError> {
    for entry in fs::read_dir(run_dir).map_err(io_err(run_dir))? {
        let path = entry.map_err(io_err(run_dir))?.path();
        let ours = path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with(EVENTS_PREFIX) && n.ends_with(EVENTS_SUFFIX));
        if ours {
            fs::remove_file(&path).map_err(io_err(&path))?;
        }
    }
    Ok(())
}

/// Names go unquoted into a CSV cell, so they must not need quoting.
fn valid_name(name: &str) -> bool {
    !name.is_empty() && !name.contains([',', '"', '\n', '\r'])
}

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

// ---- TensorBoard event file: TFRecord framing and protobuf encoding -------------------

const CRC32C_TABLE: [u32; 256] = {
    // Castagnoli polynomial, bit-reflected.
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u32;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
};

fn crc32c(data: &[u8]) -> u32 {
    !data.iter().fold(!0u32, |crc, &b| {
        CRC32C_TABLE[((crc ^ u32::from(b)) & 0xff) as usize] ^ (crc >> 8)
    })
}

/// TFRecord's masked CRC: rotated and offset so that CRCs of CRCs do not degenerate.
fn masked_crc32c(data: &[u8]) -> u32 {
    crc32c(data).rotate_right(15).wrapping_add(0xa282_ead8)
}

fn write_record(w: &mut impl Write, data: &[u8]) -> io::Result<()> {
    let len = (data.len() as u64).to_le_bytes();
    w.write_all(&len)?;
    w.write_all(&masked_crc32c(&len).to_le_bytes())?;
    w.write_all(data)?;
    w.write_all(&masked_crc32c(data).to_le_bytes())
}

const WIRE_VARINT: u8 = 0;
const WIRE_FIXED64: u8 = 1;
const WIRE_LEN: u8 = 2;
const WIRE_FIXED32: u8 = 5;

fn put_varint(buf: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        buf.push(v as u8 | 0x80);
        v >>= 7;
    }
    buf.push(v as u8);
}

fn put_key(buf: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(buf, u64::from(field) << 3 | u64::from(wire));
}

fn put_bytes(buf: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_key(buf, field, WIRE_LEN);
    put_varint(buf, bytes.len() as u64);
    buf.extend_from_slice(bytes);
}

fn put_double(buf: &mut Vec<u8>, field: u32, v: f64) {
    put_key(buf, field, WIRE_FIXED64);
    buf.extend_from_slice(&v.to_le_bytes());
}

fn put_float(buf: &mut Vec<u8>, field: u32, v: f32) {
    put_key(buf, field, WIRE_FIXED32);
    buf.extend_from_slice(&v.to_le_bytes());
}

/// `Event { wall_time = 1; file_version = 3 }`: TensorBoard expects it first in a file.
fn file_version_event(wall_time: f64) -> Vec<u8> {
    let mut event = Vec::new();
    put_double(&mut event, 1, wall_time);
    put_bytes(&mut event, 3, b"brain.Event:2");
    event
}

/// `Event { wall_time = 1; step = 2; summary = 5 { repeated value = 1 { tag = 1;
/// simple_value = 2 } } }`.
fn scalars_event(wall_time: f64, step: u64, scalars: &[(&str, f64)]) -> Vec<u8> {
    let mut summary = Vec::new();
    let mut value = Vec::new();
    for (tag, v) in scalars {
        value.clear();
        put_bytes(&mut value, 1, tag.as_bytes());
        put_float(&mut value, 2, *v as f32);
        put_bytes(&mut summary, 1, &value);
    }
    let mut event = Vec::new();
    put_double(&mut event, 1, wall_time);
    // int64 as a varint: frame counts stay far below 2^63, so the u64 bits are the same.
    put_key(&mut event, 2, WIRE_VARINT);
    put_varint(&mut event, step);
    put_bytes(&mut event, 5, &summary);
    event
}

// ---- Reading metrics.csv ----------------------------------------------------------------

/// Each scalar name's `(step, value)` points in step order.
pub type Scalars = BTreeMap<String, Vec<(u64, f64)>>;

/// Reads a run's `metrics.csv`. A step lower than the name's previous one means the run
/// resumed from an earlier checkpoint: the points from that step on belonged to the abandoned
/// stretch and are dropped, so every series is ordered by step.
pub fn read_scalars(run_dir: &Path) -> Result<Scalars, MetricsError> {
    let path = run_dir.join(CSV_NAME);
    let text = fs::read_to_string(&path).map_err(io_err(&path))?;
    let parse_err = |line: usize, msg: String| MetricsError::Parse {
        path: path.clone(),
        line,
        msg,
    };
    // A crash can cut the last row short; complete rows always end in a newline.
    let complete = &text[..text.rfind('\n').map_or(0, |i| i + 1)];
    let mut lines = complete.lines().enumerate();
    if lines.next().map(|(_, l)| l) != Some(CSV_HEADER) {
        return Err(parse_err(1, format!("expected header {CSV_HEADER:?}")));
    }
    let mut scalars = Scalars::new();
    for (i, line) in lines {
        let fields: Vec<&str> = line.split(',').collect();
        let &[step, wall_time, name, value] = fields.as_slice() else {
            return Err(parse_err(i + 1, format!("expected 4 fields: {line:?}")));
        };
        let step: u64 = step
            .parse()
            .map_err(|e| parse_err(i + 1, format!("step {step:?}: {e}")))?;
        wall_time
            .parse::<f64>()
            .map_err(|e| parse_err(i + 1, format!("wall_time {wall_time:?}: {e}")))?;
        let value: f64 = value
            .parse()
            .map_err(|e| parse_err(i + 1, format!("value {value:?}: {e}")))?;
        let series = scalars.entry(name.to_owned()).or_default();
        if series.last().is_some_and(|&(last, _)| step < last) {
            series.retain(|&(s, _)| s < step);
        }
        series.push((step, value));
    }
    Ok(scalars)
}

/// The finite points of `name` (a NaN loss must not wreck an axis range).
fn finite_series(scalars: &Scalars, name: &str) -> Vec<(u64, f64)> {
    scalars
        .get(name)
        .map(|s| s.iter().copied().filter(|(_, v)| v.is_finite()).collect())
        .unwrap_or_default()
}

// ---- Numerics shared by the plots and the summary ----------------------------------------

/// Window of the moving average: about 4% of the points, so noisy episode returns read as a
/// trend without hiding changes over a few percent of training.
fn smooth_window(len: usize) -> usize {
    (len / 25).max(1)
}

/// Centred moving average; the window shrinks at the ends instead of padding.
fn moving_average(ys: &[f64], window: usize) -> Vec<f64> {
    let half = window / 2;
    let mut prefix = Vec::with_capacity(ys.len() + 1);
    prefix.push(0.0);
    for y in ys {
        prefix.push(prefix.last().copied().unwrap_or(0.0) + y);
    }
    (0..ys.len())
        .map(|i| {
            let lo = i.saturating_sub(half);
            let hi = (i + half + 1).min(ys.len());
            (prefix[hi] - prefix[lo]) / (hi - lo) as f64
        })
        .collect()
}

fn smoothed(points: &[(u64, f64)]) -> Vec<(f64, f64)> {
    let ys: Vec<f64> = points.iter().map(|p| p.1).collect();
    let ys = moving_average(&ys, smooth_window(ys.len()));
    points
        .iter()
        .zip(ys)
        .map(|(p, y)| (p.0 as f64, y))
        .collect()
}

/// Linear interpolation on points sorted by x, held constant past either end.
fn interpolate(points: &[(f64, f64)], x: f64) -> f64 {
    let i = points.partition_point(|p| p.0 <= x);
    match (i.checked_sub(1).map(|j| points[j]), points.get(i)) {
        (Some(a), Some(b)) => a.1 + (b.1 - a.1) * (x - a.0) / (b.0 - a.0),
        (Some(a), None) => a.1,
        (None, Some(b)) => b.1,
        (None, None) => f64::NAN,
    }
}

/// Mean and sample standard deviation (0 for one value, NaN for none).
fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let std = if xs.len() > 1 {
        (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else if xs.len() == 1 {
        0.0
    } else {
        f64::NAN
    };
    (mean, std)
}

/// Mean of the last `TAIL_FRACTION` of the values (at least one).
fn tail_mean(points: &[(u64, f64)]) -> f64 {
    let k = ((points.len() as f64 * TAIL_FRACTION).ceil() as usize).max(1);
    let tail = &points[points.len().saturating_sub(k)..];
    tail.iter().map(|p| p.1).sum::<f64>() / tail.len() as f64
}

/// A range around `lo..hi` with a margin, widened when all values are equal.
fn padded(lo: f64, hi: f64) -> std::ops::Range<f64> {
    let span = hi - lo;
    let pad = if span > 0.0 {
        span * 0.05
    } else {
        (lo.abs() * 0.1).max(1.0)
    };
    lo - pad..hi + pad
}

fn bounds(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    })
}

// ---- Plots ---------------------------------------------------------------------------------

type ChartOver<'a, 'b, X, Y> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<X, Y>>;
type Chart<'a, 'b> = ChartOver<'a, 'b, RangedCoordf64, RangedCoordf64>;
type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type DrawResult = Result<(), Box<dyn Error>>;

/// Frames as 250k, 1.5M, 2G: raw frame counts are too long for tick labels.
fn fmt_frames(x: f64) -> String {
    let (scaled, unit) = match x.abs() {
        a if a >= 1e9 => (x / 1e9, "G"),
        a if a >= 1e6 => (x / 1e6, "M"),
        a if a >= 1e3 => (x / 1e3, "k"),
        _ => (x, ""),
    };
    format!("{}{unit}", trim_zeros(format!("{scaled:.2}")))
}

fn fmt_value(y: f64) -> String {
    let a = y.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{y:.1e}")
    } else {
        trim_zeros(format!("{y:.3}"))
    }
}

fn trim_zeros(s: String) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    }
}

fn draw_mesh(chart: &mut Chart<'_, '_>, y_desc: &str) -> DrawResult {
    chart
        .configure_mesh()
        .x_desc("frames")
        .y_desc(y_desc)
        .x_labels(7)
        .y_labels(7)
        .x_label_formatter(&|x| fmt_frames(*x))
        .y_label_formatter(&|y| fmt_value(*y))
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 18))
        .light_line_style(RGBColor(240, 240, 240))
        .draw()?;
    Ok(())
}

/// A titled chart over `x` and `y` (ranges of numbers, or segmented bins) on `area`.
fn build_chart<'a, 'b, X: AsRangedCoord, Y: AsRangedCoord>(
    area: &'a Area<'b>,
    title: &str,
    x: X,
    y: Y,
) -> Result<ChartOver<'a, 'b, X::CoordDescType, Y::CoordDescType>, Box<dyn Error>> {
    Ok(ChartBuilder::on(area)
        .caption(title, (FONT, 22))
        .margin(14)
        .x_label_area_size(52)
        .y_label_area_size(78)
        .build_cartesian_2d(x, y)?)
}

/// The series' legend, boxed in the upper left.
fn draw_legend<'a, 'b: 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'b>, CT>,
) -> DrawResult {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FONT, 18))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .draw()?;
    Ok(())
}

/// The label under the title: the name's last path part (`losses/value_loss` → `value_loss`).
fn short_name(name: &str) -> &str {
    name.rsplit('/').next().unwrap_or(name)
}

fn draw_no_data(area: &Area<'_>, title: &str) -> DrawResult {
    let (w, h) = area.dim_in_pixel();
    let centre = Pos::new(HPos::Center, VPos::Center);
    area.draw(&Text::new(
        title.to_owned(),
        (w as i32 / 2, 26),
        (FONT, 22).into_font().color(&BLACK).pos(centre),
    ))?;
    area.draw(&Text::new(
        "no data",
        (w as i32 / 2, h as i32 / 2),
        (FONT, 26)
            .into_font()
            .color(&RGBColor(130, 130, 130))
            .pos(centre),
    ))?;
    area.draw(&Rectangle::new(
        [(8, 8), (w as i32 - 8, h as i32 - 8)],
        RGBColor(200, 200, 200),
    ))?;
    Ok(())
}

/// Draws one PNG with a panel per scalar name (two columns); the raw curve is drawn faint
/// under its moving average. Names missing from the log get a "no data" panel.
pub fn plot_curves(run_dir: &Path, out_png: &Path, names: &[&str]) -> Result<(), MetricsError> {
    if names.is_empty() {
        return Err(plot_err(out_png, "no scalar names given"));
    }
    let scalars = read_scalars(run_dir)?;
    let panels: Vec<(&str, Vec<(u64, f64)>)> = names
        .iter()
        .map(|&name| (name, finite_series(&scalars, name)))
        .collect();
    draw_curves(out_png, &panels).map_err(|e| plot_err(out_png, e))
}

fn draw_curves(out_png: &Path, panels: &[(&str, Vec<(u64, f64)>)]) -> DrawResult {
    let cols = panels.len().min(2);
    let rows = panels.len().div_ceil(cols);
    let root = BitMapBackend::new(out_png, (PANEL.0 * cols as u32, PANEL.1 * rows as u32))
        .into_drawing_area();
    root.fill(&WHITE)?;
    for ((name, points), area) in panels.iter().zip(root.split_evenly((rows, cols))) {
        if points.is_empty() {
            draw_no_data(&area, name)?;
            continue;
        }
        let (x_lo, x_hi) = bounds(points.iter().map(|p| p.0 as f64));
        let (y_lo, y_hi) = bounds(points.iter().map(|p| p.1));
        let mut chart = build_chart(&area, name, padded(x_lo, x_hi), padded(y_lo, y_hi))?;
        draw_mesh(&mut chart, short_name(name))?;
        let raw = points.iter().map(|&(x, y)| (x as f64, y));
        let line = PALETTE[0].stroke_width(2);
        if points.len() == 1 {
            // A lone point draws no line.
            chart.draw_series(raw.map(|p| Circle::new(p, 4, PALETTE[0].filled())))?;
        } else if smooth_window(points.len()) > 1 {
            chart.draw_series(LineSeries::new(raw, PALETTE[0].mix(0.3)))?;
            chart.draw_series(LineSeries::new(smoothed(points), line))?;
        } else {
            chart.draw_series(LineSeries::new(raw, line))?;
        }
    }
    root.present()?;
    Ok(())
}

/// One ablation group's runs that logged the scalar, and those that did not.
struct GroupRuns<'a> {
    label: &'a str,
    runs: Vec<(&'a Path, Vec<(u64, f64)>)>,
    without_data: Vec<&'a Path>,
}

fn load_groups<'a>(
    groups: &'a [(String, Vec<PathBuf>)],
    name: &str,
) -> Result<Vec<GroupRuns<'a>>, MetricsError> {
    groups
        .iter()
        .map(|(label, dirs)| {
            let mut group = GroupRuns {
                label,
                runs: Vec::new(),
                without_data: Vec::new(),
            };
            for dir in dirs {
                let points = finite_series(&read_scalars(dir)?, name);
                if points.is_empty() {
                    group.without_data.push(dir);
                } else {
                    group.runs.push((dir, points));
                }
            }
            Ok(group)
        })
        .collect()
}

/// One group's curve on the common frame grid.
struct Band {
    label: String,
    color: RGBColor,
    /// (frames, mean, std) per grid point.
    points: Vec<(f64, f64, f64)>,
}

/// Draws Fig. 3 style ablation curves: each group's seeds are smoothed, resampled by linear
/// interpolation onto a common 50-point frame grid spanning the frames every run covers, and
/// drawn as the mean with a ±1 std band. Groups with no data are named in the title.
pub fn plot_runs(
    groups: &[(String, Vec<PathBuf>)],
    name: &str,
    out_png: &Path,
) -> Result<(), MetricsError> {
    let loaded = load_groups(groups, name)?;
    let all_runs = || loaded.iter().flat_map(|g| &g.runs).map(|r| &r.1);
    // Only frames every seed reached: extrapolating a short seed would fake its curve.
    let lo = all_runs().map(|r| r[0].0).max();
    let hi = all_runs().filter_map(|r| r.last()).map(|p| p.0).min();
    let (Some(lo), Some(hi)) = (lo, hi) else {
        return Err(MetricsError::NoData(name.to_owned()));
    };
    if lo > hi {
        return Err(plot_err(out_png, "the runs share no frame range"));
    }
    let (lo, hi) = (lo as f64, hi as f64);
    let grid: Vec<f64> = (0..GRID_POINTS)
        .map(|i| lo + (hi - lo) * i as f64 / (GRID_POINTS - 1) as f64)
        .collect();
    let bands: Vec<Band> = loaded
        .iter()
        .enumerate()
        .filter(|(_, g)| !g.runs.is_empty())
        .map(|(i, g)| {
            let curves: Vec<Vec<(f64, f64)>> = g.runs.iter().map(|r| smoothed(&r.1)).collect();
            let points = grid
                .iter()
                .map(|&x| {
                    let ys: Vec<f64> = curves.iter().map(|c| interpolate(c, x)).collect();
                    let (mean, std) = mean_std(&ys);
                    (x, mean, std)
                })
                .collect();
            Band {
                label: format!("{} (n={})", g.label, g.runs.len()),
                // By position in `groups`, so a group keeps its colour across figures.
                color: PALETTE[i % PALETTE.len()],
                points,
            }
        })
        .collect();
    let mut title = format!("{name}: mean ± 1 std over seeds");
    let missing: Vec<&str> = loaded
        .iter()
        .filter(|g| g.runs.is_empty())
        .map(|g| g.label)
        .collect();
    if !missing.is_empty() {
        title += &format!(" (no data: {})", missing.join(", "));
    }
    draw_bands(out_png, &title, short_name(name), &bands).map_err(|e| plot_err(out_png, e))
}

fn draw_bands(out_png: &Path, title: &str, y_desc: &str, bands: &[Band]) -> DrawResult {
    let root = BitMapBackend::new(out_png, RUNS_PLOT).into_drawing_area();
    root.fill(&WHITE)?;
    let (x_lo, x_hi) = bounds(bands.iter().flat_map(|b| &b.points).map(|p| p.0));
    let (y_lo, y_hi) = bounds(
        bands
            .iter()
            .flat_map(|b| &b.points)
            .flat_map(|&(_, m, s)| [m - s, m + s]),
    );
    let mut chart = build_chart(&root, title, padded(x_lo, x_hi), padded(y_lo, y_hi))?;
    draw_mesh(&mut chart, y_desc)?;
    // Bands first, so no group's band covers another group's mean line.
    for band in bands {
        let upper = band.points.iter().map(|&(x, m, s)| (x, m + s));
        let lower = band.points.iter().rev().map(|&(x, m, s)| (x, m - s));
        let outline: Vec<(f64, f64)> = upper.chain(lower).collect();
        let fill = band.color.mix(0.2).filled();
        chart.draw_series(std::iter::once(Polygon::new(outline, fill)))?;
    }
    for band in bands {
        let color = band.color;
        chart
            .draw_series(LineSeries::new(
                band.points.iter().map(|&(x, m, _)| (x, m)),
                color.stroke_width(3),
            ))?
            .label(&band.label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], color.stroke_width(3)));
    }
    draw_legend(&mut chart)?;
    root.present()?;
    Ok(())
}

/// One row of values in [0, 1], one per bin of [`plot_bins`], and its legend.
pub struct BinSeries<'a> {
    pub label: &'a str,
    pub values: Vec<f64>,
}

/// Draws values in [0, 1] over named bins: `bars` as light bars (each bin's share of the
/// steps, say) under each of `lines` as a line with a point per bin.
pub fn plot_bins(
    out_png: &Path,
    title: &str,
    x_desc: &str,
    bins: &[String],
    bars: &BinSeries,
    lines: &[BinSeries],
) -> Result<(), MetricsError> {
    let ragged = std::iter::once(bars)
        .chain(lines)
        .any(|s| s.values.len() != bins.len());
    if bins.is_empty() || ragged {
        return Err(plot_err(
            out_png,
            format!(
                "every series needs one value for each of {} bins",
                bins.len()
            ),
        ));
    }
    draw_bins(out_png, title, x_desc, bins, bars, lines).map_err(|e| plot_err(out_png, e))
}

fn draw_bins(
    out_png: &Path,
    title: &str,
    x_desc: &str,
    bins: &[String],
    bars: &BinSeries,
    lines: &[BinSeries],
) -> DrawResult {
    let root = BitMapBackend::new(out_png, RUNS_PLOT).into_drawing_area();
    root.fill(&WHITE)?;
    // A segmented a..b has a segment for b too: the last bin's is `bins.len() - 1`.
    let x = (0..bins.len() as u32 - 1).into_segmented();
    let mut chart = build_chart(&root, title, x, 0f64..1.05f64)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc("share")
        .x_labels(bins.len())
        .x_label_formatter(&|v| match v {
            SegmentValue::CenterOf(i) | SegmentValue::Exact(i) => {
                bins.get(*i as usize).cloned().unwrap_or_default()
            }
            SegmentValue::Last => String::new(),
        })
        .y_labels(6)
        .y_label_formatter(&|y| fmt_value(*y))
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 18))
        .light_line_style(RGBColor(240, 240, 240))
        .draw()?;
    let grey = RGBColor(205, 205, 205);
    chart
        .draw_series(
            Histogram::vertical(&chart)
                .style(grey.filled())
                .margin(24)
                .data(bars.values.iter().enumerate().map(|(i, &v)| (i as u32, v))),
        )?
        .label(bars.label)
        .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 24, y + 6)], grey.filled()));
    for (k, line) in lines.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        let points: Vec<(SegmentValue<u32>, f64)> = line
            .values
            .iter()
            .enumerate()
            .map(|(i, &v)| (SegmentValue::CenterOf(i as u32), v))
            .collect();
        chart
            .draw_series(LineSeries::new(points.clone(), color.stroke_width(3)))?
            .label(line.label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], color.stroke_width(3)));
        chart.draw_series(
            points
                .into_iter()
                .map(|p| Circle::new(p, 5, color.filled())),
        )?;
    }
    draw_legend(&mut chart)?;
    root.present()?;
    Ok(())
}

/// Per group: each seed's final score (mean of its last 10% of values), their mean and sample
/// std across seeds, the frames all seeds reached, and the runs that never logged `name`.
pub fn summarize_runs(
    groups: &[(String, Vec<PathBuf>)],
    name: &str,
) -> Result<serde_json::Value, MetricsError> {
    let loaded = load_groups(groups, name)?;
    let groups: Vec<serde_json::Value> = loaded
        .iter()
        .map(|g| {
            let finals: Vec<f64> = g.runs.iter().map(|r| tail_mean(&r.1)).collect();
            let (mean, std) = mean_std(&finals);
            let frames = g.runs.iter().filter_map(|r| r.1.last()).map(|p| p.0).min();
            let runs: Vec<serde_json::Value> = g
                .runs
                .iter()
                .zip(&finals)
                .map(|((dir, points), fin)| {
                    json!({
                        "dir": dir,
                        "final": fin,
                        "frames": points.last().map(|p| p.0),
                        "points": points.len(),
                    })
                })
                .collect();
            json!({
                "group": g.label,
                "seeds": g.runs.len(),
                "final_mean": mean,
                "final_std": std,
                "frames": frames,
                "runs": runs,
                "runs_without_data": g.without_data,
            })
        })
        .collect();
    Ok(json!({ "name": name, "tail_fraction": TAIL_FRACTION, "groups": groups }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_check_value() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn csv_round_trip_and_resume_append() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = Metrics::create(dir.path(), false).unwrap();
        m.log(100, &[("charts/SPS", 1234.5), ("losses/value_loss", 1e-7)])
            .unwrap();
        m.log(200, &[("charts/SPS", f64::NAN)]).unwrap();
        drop(m);
        let s = read_scalars(dir.path()).unwrap();
        assert_eq!(s["charts/SPS"][0], (100, 1234.5));
        assert!(s["charts/SPS"][1].1.is_nan());
        assert_eq!(s["losses/value_loss"], vec![(100, 1e-7)]);

        // A crash mid-row leaves an unterminated line: readers skip it, resume drops it.
        let csv = dir.path().join(CSV_NAME);
        OpenOptions::new()
            .append(true)
            .open(&csv)
            .unwrap()
            .write_all(b"300,17")
            .unwrap();
        assert_eq!(read_scalars(dir.path()).unwrap()["charts/SPS"].len(), 2);
        let mut m = Metrics::create(dir.path(), true).unwrap();
        m.log(300, &[("charts/SPS", 7.0)]).unwrap();
        let text = fs::read_to_string(&csv).unwrap();
        assert_eq!(text.matches(CSV_HEADER).count(), 1);
        assert_eq!(text.lines().count(), 5);
        let s = read_scalars(dir.path()).unwrap();
        assert_eq!(s["charts/SPS"].len(), 3);
        assert_eq!(s["charts/SPS"][2], (300, 7.0));

        // A fresh run starts over, event files included.
        drop(m);
        let m = Metrics::create(dir.path(), false).unwrap();
        assert!(read_scalars(dir.path()).unwrap().is_empty());
        let events: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.to_string_lossy().contains(EVENTS_PREFIX))
            .collect();
        assert_eq!(events, vec![m.events_path().to_owned()]);
    }

    #[test]
    fn resumed_rewind_drops_abandoned_points() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = Metrics::create(dir.path(), false).unwrap();
        for step in [10, 20, 30, 40] {
            m.log(step, &[("x", step as f64)]).unwrap();
        }
        drop(m);
        // Resumed from a checkpoint at step 20: 30 and 40 are redone.
        let mut m = Metrics::create(dir.path(), true).unwrap();
        m.log(30, &[("x", -30.0)]).unwrap();
        let s = read_scalars(dir.path()).unwrap();
        assert_eq!(s["x"], vec![(10, 10.0), (20, 20.0), (30, -30.0)]);
    }

    #[test]
    fn rejects_names_that_need_quoting() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = Metrics::create(dir.path(), false).unwrap();
        for bad in ["a,b", "", "a\nb", "q\""] {
            assert!(matches!(
                m.log(1, &[("ok", 1.0), (bad, 1.0)]),
                Err(MetricsError::BadName(_))
            ));
        }
        // Nothing from a rejected call was written.
        assert!(read_scalars(dir.path()).unwrap().is_empty());
    }

    #[test]
    fn resume_refuses_a_foreign_csv() {
        let dir = tempfile::tempdir().unwrap();
        fs::write(dir.path().join(CSV_NAME), "a,b\n1,2\n").unwrap();
        assert!(matches!(
            Metrics::create(dir.path(), true),
            Err(MetricsError::Parse { .. })
        ));
    }

    /// A decoded protobuf field value.
    #[derive(Debug, Clone, PartialEq)]
    enum Field {
        Varint(u64),
        Fixed64([u8; 8]),
        Bytes(Vec<u8>),
        Fixed32([u8; 4]),
    }

    fn take<'a>(buf: &mut &'a [u8], n: usize) -> &'a [u8] {
        let (head, rest) = buf.split_at(n);
        *buf = rest;
        head
    }

    fn varint(buf: &mut &[u8]) -> u64 {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = take(buf, 1)[0];
            v |= u64::from(b & 0x7f) << shift;
            if b < 0x80 {
                return v;
            }
        }
        panic!("varint too long")
    }

    fn fields(mut msg: &[u8]) -> Vec<(u64, Field)> {
        let mut out = Vec::new();
        while !msg.is_empty() {
            let key = varint(&mut msg);
            let field = match (key & 7) as u8 {
                WIRE_VARINT => Field::Varint(varint(&mut msg)),
                WIRE_FIXED64 => Field::Fixed64(take(&mut msg, 8).try_into().unwrap()),
                WIRE_LEN => {
                    let n = varint(&mut msg) as usize;
                    Field::Bytes(take(&mut msg, n).to_vec())
                }
                WIRE_FIXED32 => Field::Fixed32(take(&mut msg, 4).try_into().unwrap()),
                w => panic!("unexpected wire type {w}"),
            };
            out.push((key >> 3, field));
        }
        out
    }

    fn records(mut file: &[u8]) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        while !file.is_empty() {
            let len = take(&mut file, 8);
            let len_crc = u32::from_le_bytes(take(&mut file, 4).try_into().unwrap());
            assert_eq!(len_crc, masked_crc32c(len), "length CRC");
            let n = u64::from_le_bytes(len.try_into().unwrap()) as usize;
            let data = take(&mut file, n);
            let data_crc = u32::from_le_bytes(take(&mut file, 4).try_into().unwrap());
            assert_eq!(data_crc, masked_crc32c(data), "data CRC");
            out.push(data.to_vec());
        }
        out
    }

    /// Decodes one scalar `Event` into (wall_time, step, [(tag, simple_value)]).
    fn decode_scalars(event: &[u8]) -> (f64, u64, Vec<(String, f32)>) {
        let (mut wall, mut step, mut values) = (0.0, 0, Vec::new());
        for (num, f) in fields(event) {
            match (num, f) {
                (1, Field::Fixed64(b)) => wall = f64::from_le_bytes(b),
                (2, Field::Varint(v)) => step = v,
                (5, Field::Bytes(summary)) => {
                    for (num, value) in fields(&summary) {
                        let (1, Field::Bytes(value)) = (num, value) else {
                            panic!("bad Summary field")
                        };
                        let (mut tag, mut simple) = (String::new(), f32::NAN);
                        for (num, f) in fields(&value) {
                            match (num, f) {
                                (1, Field::Bytes(t)) => tag = String::from_utf8(t).unwrap(),
                                (2, Field::Fixed32(b)) => simple = f32::from_le_bytes(b),
                                other => panic!("bad Value field {other:?}"),
                            }
                        }
                        values.push((tag, simple));
                    }
                }
                other => panic!("bad Event field {other:?}"),
            }
        }
        (wall, step, values)
    }

    #[test]
    fn tfevents_decode_back() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = Metrics::create(dir.path(), false).unwrap();
        let logged: Vec<(u64, Vec<(&str, f64)>)> = vec![
            (0, vec![("charts/episodic_return", -3.25)]),
            (
                4096,
                vec![("losses/value_loss", 0.125), ("charts/SPS", 2500.0)],
            ),
            (u64::from(u32::MAX) + 7, vec![("losses/mask_loss", 1e-3)]),
        ];
        for (step, scalars) in &logged {
            m.log(*step, scalars).unwrap();
        }
        let name = m.events_path().file_name().unwrap().to_str().unwrap();
        assert!(name.starts_with(EVENTS_PREFIX) && name.ends_with(EVENTS_SUFFIX));
        let bytes = fs::read(m.events_path()).unwrap();
        let recs = records(&bytes);
        assert_eq!(recs.len(), 1 + logged.len());

        let header = fields(&recs[0]);
        assert!(matches!(header[0], (1, Field::Fixed64(b)) if f64::from_le_bytes(b) > 1.6e9));
        assert_eq!(header[1], (3, Field::Bytes(b"brain.Event:2".to_vec())));

        for (rec, (step, scalars)) in recs[1..].iter().zip(&logged) {
            let (wall, got_step, values) = decode_scalars(rec);
            assert!(wall > 1.6e9);
            assert_eq!(got_step, *step);
            let want: Vec<(String, f32)> = scalars
                .iter()
                .map(|&(t, v)| (t.to_owned(), v as f32))
                .collect();
            assert_eq!(values, want);
        }
    }

    #[test]
    fn numerics() {
        assert_eq!(
            moving_average(&[1.0, 2.0, 3.0, 4.0], 3),
            [1.5, 2.0, 3.0, 3.5]
        );
        let pts = [(0.0, 0.0), (10.0, 10.0), (10.0, 20.0), (20.0, 0.0)];
        assert_eq!(interpolate(&pts, -5.0), 0.0);
        assert_eq!(interpolate(&pts, 5.0), 5.0);
        assert_eq!(interpolate(&pts, 15.0), 10.0);
        assert_eq!(interpolate(&pts, 99.0), 0.0);
        let (m, s) = mean_std(&[1.0, 2.0, 3.0]);
        assert_eq!((m, s), (2.0, 1.0));
        assert_eq!(mean_std(&[4.0]), (4.0, 0.0));
        let points: Vec<(u64, f64)> = (0..20).map(|i| (i, i as f64)).collect();
        assert_eq!(tail_mean(&points), 18.5);
        assert_eq!(fmt_frames(1_500_000.0), "1.5M");
        assert_eq!(fmt_frames(250_000.0), "250k");
        assert_eq!(fmt_frames(0.0), "0");
        assert_eq!(fmt_value(0.25), "0.25");
        assert_eq!(fmt_value(2e-5), "2.0e-5");
    }

    /// A synthetic run: a noisy rising return, a decaying loss, a constant SPS.
    fn synthetic_run(dir: &Path, seed: u64, frames: u64, level: f64) {
        let mut m = Metrics::create(dir, false).unwrap();
        let mut state = seed.wrapping_mul(6_364_136_223_846_793_005) | 1;
        for i in 0..200u64 {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            let noise = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            let step = (i + 1) * frames / 200;
            let t = i as f64 / 200.0;
            m.log(
                step,
                &[
                    ("charts/episodic_return", level * t + 4.0 * noise),
                    ("losses/value_loss", (-3.0 * t).exp() + 0.05 * noise),
                    ("charts/SPS", 2400.0),
                ],
            )
            .unwrap();
        }
    }

    fn assert_png(path: &Path) {
        let bytes = fs::read(path).unwrap();
        assert!(bytes.len() > 1000, "PNG too small: {}", bytes.len());
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    }

    /// Copies a test output into `$D2AH_METRICS_KEEP_DIR`, if set, to look at by hand.
    fn keep(path: &Path) {
        if let Ok(dir) = std::env::var("D2AH_METRICS_KEEP_DIR") {
            fs::copy(path, Path::new(&dir).join(path.file_name().unwrap())).unwrap();
        }
    }

    #[test]
    fn plot_bins_draws_one_value_per_bin_and_refuses_a_ragged_series() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("bins.png");
        let bins: Vec<String> = ["20-39", "40-79", "80+"].map(String::from).to_vec();
        let bars = BinSeries {
            label: "share",
            values: vec![0.2, 0.3, 0.5],
        };
        let line = BinSeries {
            label: "recall",
            values: vec![0.35, 0.6, 0.9],
        };
        plot_bins(&png, "recall by size", "pixels", &bins, &bars, &[line]).unwrap();
        assert_png(&png);
        assert_eq!(
            image::image_dimensions(&png).unwrap(),
            (RUNS_PLOT.0, RUNS_PLOT.1)
        );
        keep(&png);
        let short = BinSeries {
            label: "recall",
            values: vec![0.35],
        };
        let err = plot_bins(&png, "t", "x", &bins, &bars, &[short]).unwrap_err();
        assert!(
            err.to_string().contains("one value for each of 3 bins"),
            "{err}"
        );
        let err = plot_bins(&png, "t", "x", &[], &bars, &[]).unwrap_err();
        assert!(err.to_string().contains("0 bins"), "{err}");
    }

    #[test]
    fn plot_curves_writes_png() {
        let dir = tempfile::tempdir().unwrap();
        synthetic_run(dir.path(), 1, 2_000_000, 20.0);
        let png = dir.path().join("curves.png");
        let names = [
            "charts/episodic_return",
            "losses/value_loss",
            "losses/mask_loss",
            "charts/SPS",
        ];
        plot_curves(dir.path(), &png, &names).unwrap();
        assert_png(&png);
        keep(&png);
        keep(&dir.path().join(CSV_NAME));
        for entry in fs::read_dir(dir.path()).unwrap() {
            let path = entry.unwrap().path();
            if path.to_string_lossy().contains(EVENTS_PREFIX) {
                keep(&path);
            }
        }
    }

    #[test]
    fn plot_runs_and_summary() {
        let dir = tempfile::tempdir().unwrap();
        let mut groups = Vec::new();
        for (g, (label, level)) in [("full", 20.0), ("w/o D2A", 12.0), ("w/o IRS", 8.0)]
            .into_iter()
            .enumerate()
        {
            let runs: Vec<PathBuf> = (0..3)
                .map(|seed| {
                    let run = dir.path().join(format!("g{g}s{seed}"));
                    // Unequal lengths: the grid must stop where the shortest seed does.
                    synthetic_run(
                        &run,
                        10 * g as u64 + seed,
                        1_800_000 + seed * 100_000,
                        level,
                    );
                    run
                })
                .collect();
            groups.push((label.to_owned(), runs));
        }
        let empty = dir.path().join("empty");
        Metrics::create(&empty, false).unwrap();
        groups.push(("w/o RBAM".to_owned(), vec![empty.clone()]));

        let png = dir.path().join("ablation.png");
        plot_runs(&groups, "charts/episodic_return", &png).unwrap();
        assert_png(&png);
        keep(&png);
        assert!(matches!(
            plot_runs(&groups[3..], "charts/episodic_return", &png),
            Err(MetricsError::NoData(_))
        ));

        let summary = summarize_runs(&groups, "charts/SPS").unwrap();
        let full = &summary["groups"][0];
        assert_eq!(full["group"], "full");
        assert_eq!(full["seeds"], 3);
        assert_eq!(full["final_mean"], 2400.0);
        assert_eq!(full["final_std"], 0.0);
        assert_eq!(full["frames"], 1_800_000);
        assert_eq!(full["runs"][2]["frames"], 2_000_000);
        let rbam = &summary["groups"][3];
        assert_eq!(rbam["seeds"], 0);
        assert!(rbam["final_mean"].is_null());
        assert_eq!(rbam["runs_without_data"][0], json!(empty));
    }
}
