//! Datasets of one's own (`[data] dataset = "custom"`): three file formats read into [`Row`]s,
//! scenes cut with the config's lengths, and [`check_files`], which says what a file holds and what
//! was rejected, with file and line (`trajevo-rs data check --format F`).
//!
//! - Social-GAN text (`frame ped_id x y`) and CSV (`frame,agent,x,y` with a header) are tracks:
//!   scenes are windows of `obs_len + pred_len` consecutive frames by the Social-GAN rule
//!   ([`build_windows`]), with `frame_step` (when given) marking a window over a gap.
//! - TrajNet++ ndjson names its scenes (`{"scene": {"id", "p", "s", "e"}}`): they are taken as
//!   given, each with the agents present in all of its frames, its primary pedestrian `p` first and
//!   recorded in [`SceneMeta::primary`](crate::SceneMeta).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use trajevo_types::{DataFormat, Shape};

use crate::scenes::{on_step, round4};
use crate::{DataError, Row, SceneMeta, SceneSet, build_windows, parse_str};

/// How to read and cut a dataset of one's own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CustomSpec {
    pub format: DataFormat,
    pub shape: Shape,
    /// Frame-id difference of two consecutive time steps; `None`: any gap counts as one step.
    pub frame_step: Option<f64>,
    /// Positions are multiplied by this on reading (pixels to metres, say).
    pub scale: f64,
}

/// One row (or scene line) that was not taken, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    pub line: usize,
    pub reason: String,
}

/// A TrajNet++ scene line: `id`, primary pedestrian `p`, frames `s..=e`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct SceneLine {
    id: f64,
    primary: f64,
    start: f64,
    end: f64,
    line: usize,
}

/// A file read leniently: the rows it has, the scene lines (TrajNet++) and what was rejected.
#[derive(Debug, Default)]
struct Parsed {
    rows: Vec<Row>,
    scenes: Vec<SceneLine>,
    rejected: Vec<Rejection>,
}

/// The files of `entries` (a file is itself; a folder gives its files of the format's extensions,
/// not recursing), in the order given, each folder's in sorted name order. A name of the format's
/// extensions that is not a file to read (a symbolic link that leads nowhere or loops, a FIFO or a
/// device) is an error naming it: nothing the folder holds is skipped unsaid.
pub fn list_files(entries: &[PathBuf], format: DataFormat) -> Result<Vec<PathBuf>, DataError> {
    list(entries, format)?.into_iter().collect()
}

/// Why `path` (whose metadata does not follow) is not a data file, if it is a link that leads
/// nowhere, one in a loop, or not a regular file.
fn not_readable(path: &Path) -> Option<DataError> {
    let bad = |reason: String| DataError::BadLink { path: path.to_path_buf(), reason };
    match std::fs::metadata(path) {
        Ok(m) if m.is_file() || m.is_dir() => None,
        Ok(_) => Some(DataError::Custom {
            path: path.to_path_buf(),
            message: "is not a regular file (a FIFO, a socket or a device), so it is not read; remove it or \
                      replace it with the file"
                .into(),
        }),
        Err(e) if std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink()) => {
            let target = std::fs::read_link(path).map(|t| t.display().to_string()).unwrap_or_else(|_| "?".into());
            Some(if e.raw_os_error() == Some(libc::ELOOP) {
                bad(format!("is a symbolic link in a loop (to {target}, which leads back to a link)"))
            } else {
                bad(format!("is a symbolic link to {target}, which does not exist"))
            })
        }
        Err(source) => Some(DataError::Io { path: path.to_path_buf(), source }),
    }
}

/// [`list_files`], with each entry that is not a file to read kept as its error (for `data check`).
fn list(entries: &[PathBuf], format: DataFormat) -> Result<Vec<Result<PathBuf, DataError>>, DataError> {
    let mut files = Vec::new();
    for entry in entries {
        if entry.is_dir() {
            let read = std::fs::read_dir(entry).map_err(|source| DataError::Io { path: entry.clone(), source })?;
            let mut found = Vec::new();
            for item in read {
                let path = item.map_err(|source| DataError::Io { path: entry.clone(), source })?.path();
                let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
                if !ext.is_some_and(|e| format.extensions().contains(&e.as_str())) {
                    continue;
                }
                match not_readable(&path) {
                    Some(problem) => found.push(Err(problem)),
                    // Folders are not searched inside a folder.
                    None if path.is_file() => found.push(Ok(path)),
                    None => {}
                }
            }
            if found.is_empty() {
                return Err(DataError::Custom {
                    path: entry.clone(),
                    message: format!(
                        "no {format} files (*.{}) in this folder; check data.format and the folder",
                        format.extensions().join(", *.")
                    ),
                });
            }
            found.sort_by(|a, b| entry_path(a).cmp(entry_path(b)));
            files.extend(found);
        } else if entry.is_file() {
            files.push(Ok(entry.clone()));
        } else if let Some(problem) = not_readable(entry) {
            return Err(problem);
        } else {
            return Err(DataError::Custom {
                path: entry.clone(),
                message: "does not exist (a data file or folder listed in the config)".into(),
            });
        }
    }
    Ok(files)
}

fn entry_path(entry: &Result<PathBuf, DataError>) -> &Path {
    match entry {
        Ok(path) => path,
        Err(problem) => problem_path(problem),
    }
}

/// The path a listing problem ([`not_readable`]) names.
fn problem_path(problem: &DataError) -> &Path {
    match problem {
        DataError::BadLink { path, .. } | DataError::Custom { path, .. } | DataError::Io { path, .. } => path,
        _ => Path::new(""),
    }
}

/// Loads `files` into one [`SceneSet`] by `spec`. A rejected row or scene line (malformed, NaN, a
/// duplicate) is an error naming its file and line: `trajevo-rs data check` lists them all.
pub fn load_files(files: &[PathBuf], spec: &CustomSpec) -> Result<SceneSet, DataError> {
    let mut set = SceneSet { shape: spec.shape, ..SceneSet::default() };
    for path in files {
        let (scenes, rejected) = read_file(path, spec)?;
        if let Some(first) = rejected.into_iter().next() {
            return Err(DataError::Rejected { path: path.clone(), line: first.line, reason: first.reason });
        }
        set.append(scenes);
    }
    Ok(set)
}

/// One file's scenes and what was rejected (rows, scene lines, and for TrajNet++ whole scenes).
fn read_file(path: &Path, spec: &CustomSpec) -> Result<(SceneSet, Vec<Rejection>), DataError> {
    let text = crate::read_text(path)?;
    let mut parsed = parse(&text, path, spec.format)?;
    for row in &mut parsed.rows {
        row.x *= spec.scale;
        row.y *= spec.scale;
    }
    let mut rejected = std::mem::take(&mut parsed.rejected);
    let repeated = duplicates(&parsed.rows);
    if !repeated.is_empty() {
        // The first row of each (frame, agent) stays, so that `data check` can still count the
        // scenes; a load fails on the rejection anyway.
        let lines: std::collections::HashSet<usize> = repeated.iter().map(|r| r.line).collect();
        parsed.rows.retain(|r| !lines.contains(&r.line));
    }
    rejected.extend(repeated);
    rejected.sort_by_key(|r| r.line);
    let scenes = match spec.format {
        DataFormat::Trajnet => {
            let (set, dropped) = trajnet_scenes(&parsed, path, spec);
            rejected.extend(dropped);
            set
        }
        _ => build_windows(&parsed.rows, path, spec.shape, spec.frame_step)?,
    };
    Ok((scenes, rejected))
}

fn parse(text: &str, path: &Path, format: DataFormat) -> Result<Parsed, DataError> {
    let parsed = match format {
        DataFormat::SocialGan => parse_social_gan(text, path),
        DataFormat::Csv => parse_csv(text),
        DataFormat::Trajnet => parse_trajnet(text),
    };
    if parsed.rows.is_empty() && parsed.rejected.is_empty() {
        return Err(DataError::EmptyFile { path: path.to_path_buf() });
    }
    Ok(parsed)
}

/// The benchmark's strict parser, line by line, so that one bad line rejects that line only.
fn parse_social_gan(text: &str, path: &Path) -> Parsed {
    let mut out = Parsed::default();
    for (index, raw) in text.lines().enumerate() {
        if raw.trim().is_empty() {
            continue;
        }
        match parse_str(raw, path) {
            Ok(rows) => out.rows.extend(rows.into_iter().map(|r| Row { line: index + 1, ..r })),
            Err(e) => out.rejected.push(Rejection { line: index + 1, reason: reason_of(&e) }),
        }
    }
    out
}

/// The message of a one-line parse error without its `path:line:` prefix.
fn reason_of(e: &DataError) -> String {
    let text = e.to_string();
    match text.split_once(": ") {
        Some((_, rest)) if matches!(e, DataError::ColumnCount { .. } | DataError::NotNumeric { .. }) => {
            rest.to_string()
        }
        Some((_, rest)) if matches!(e, DataError::NotFinite { .. } | DataError::NotFloat32 { .. }) => {
            rest.split(';').next().unwrap_or(rest).to_string()
        }
        _ => text,
    }
}

/// A number field: finite, and (for positions) within float32.
fn number(field: &str, name: &str, position: bool) -> Result<f64, String> {
    let value: f64 = field.trim().parse().map_err(|_| format!("{name} is not a number: {:?}", field.trim()))?;
    if !value.is_finite() {
        return Err(format!("{name} is not finite: {:?} (NaN or infinity)", field.trim()));
    }
    if position && !(value as f32).is_finite() {
        return Err(format!("{name} is {value}, beyond what float32 (a candidate's input) can hold"));
    }
    Ok(value)
}

fn parse_csv(text: &str) -> Parsed {
    let mut out = Parsed::default();
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((header_index, header)) = lines.next() else { return out };
    let names: Vec<String> = header.split(',').map(|h| h.trim().to_ascii_lowercase()).collect();
    let mut columns = [0usize; 4];
    for (slot, want) in columns.iter_mut().zip(["frame", "agent", "x", "y"]) {
        let at: Vec<usize> = names.iter().enumerate().filter(|(_, n)| *n == want).map(|(i, _)| i + 1).collect();
        if at.len() > 1 {
            let columns: Vec<String> = at.iter().map(usize::to_string).collect();
            out.rejected.push(Rejection {
                line: header_index + 1,
                reason: format!(
                    "the header {header:?} names {want:?} {} times (columns {}): which one is it? Rename or remove \
                     all but one",
                    at.len(),
                    columns.join(" and ")
                ),
            });
            return out;
        }
        match at.first() {
            Some(&i) => *slot = i - 1,
            None => {
                out.rejected.push(Rejection {
                    line: header_index + 1,
                    reason: format!("the header {header:?} has no column {want:?} (it needs frame,agent,x,y)"),
                });
                return out;
            }
        }
    }
    for (index, raw) in lines {
        let line = index + 1;
        let fields: Vec<&str> = raw.split(',').collect();
        if fields.len() != names.len() {
            out.rejected.push(Rejection {
                line,
                reason: format!(
                    "expected {} comma-separated fields (as the header), found {}",
                    names.len(),
                    fields.len()
                ),
            });
            continue;
        }
        let values: Result<Vec<f64>, String> = columns
            .iter()
            .zip(["frame", "agent", "x", "y"])
            .enumerate()
            .map(|(i, (&c, name))| number(fields[c], name, i >= 2))
            .collect();
        match values {
            Ok(v) => out.rows.push(Row { frame: v[0], ped: v[1], x: v[2], y: v[3], line }),
            Err(reason) => out.rejected.push(Rejection { line, reason }),
        }
    }
    out
}

fn parse_trajnet(text: &str) -> Parsed {
    let mut out = Parsed::default();
    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        if raw.trim().is_empty() {
            continue;
        }
        let value: serde_json::Value = match serde_json::from_str(raw) {
            Ok(v) => v,
            Err(e) => {
                out.rejected.push(Rejection { line, reason: format!("not a JSON object: {e}") });
                continue;
            }
        };
        // Numbers as JSON numbers; `null` (TrajNet++'s missing value) and NaN count as not finite.
        let field = |obj: &serde_json::Value, key: &str, position: bool| -> Result<f64, String> {
            match obj.get(key) {
                Some(serde_json::Value::Number(n)) => number(&n.to_string(), key, position),
                Some(serde_json::Value::Null) => Err(format!("{key} is null (NaN)")),
                Some(other) => Err(format!("{key} is not a number: {other}")),
                None => Err(format!("no {key:?} field")),
            }
        };
        if let Some(track) = value.get("track") {
            let row = (|| {
                Ok::<Row, String>(Row {
                    frame: field(track, "f", false)?,
                    ped: field(track, "p", false)?,
                    x: field(track, "x", true)?,
                    y: field(track, "y", true)?,
                    line,
                })
            })();
            match row {
                Ok(row) => out.rows.push(row),
                Err(reason) => out.rejected.push(Rejection { line, reason: format!("track: {reason}") }),
            }
        } else if let Some(scene) = value.get("scene") {
            let parsed = (|| {
                Ok::<SceneLine, String>(SceneLine {
                    id: field(scene, "id", false)?,
                    primary: field(scene, "p", false)?,
                    start: field(scene, "s", false)?,
                    end: field(scene, "e", false)?,
                    line,
                })
            })();
            match parsed {
                Ok(s) if s.end < s.start => out.rejected.push(Rejection {
                    line,
                    reason: format!("scene {}: ends (e = {}) before it starts (s = {})", s.id, s.end, s.start),
                }),
                Ok(s) => out.scenes.push(s),
                Err(reason) => out.rejected.push(Rejection { line, reason: format!("scene: {reason}") }),
            }
        } else {
            out.rejected
                .push(Rejection { line, reason: "neither a {\"scene\": ...} nor a {\"track\": ...} line".into() });
        }
    }
    out
}

/// Every (frame, agent) after its first row.
fn duplicates(rows: &[Row]) -> Vec<Rejection> {
    let mut seen: HashMap<(u64, u64), usize> = HashMap::with_capacity(rows.len());
    let mut out = Vec::new();
    for r in rows {
        match seen.get(&(r.frame.to_bits(), r.ped.to_bits())) {
            Some(&first) => out.push(Rejection {
                line: r.line,
                reason: format!(
                    "duplicate: agent {} appears twice in frame {} (first at line {first})",
                    r.ped, r.frame
                ),
            }),
            None => {
                seen.insert((r.frame.to_bits(), r.ped.to_bits()), r.line);
            }
        }
    }
    out
}

/// TrajNet++ scenes as given: frames `s..=e` (those with track rows), which must be
/// `obs_len + pred_len` frames evenly `frame_step` apart (when given); agents in all of them,
/// the primary first, the others by ascending id. A scene that does not fit is rejected with its line.
fn trajnet_scenes(parsed: &Parsed, path: &Path, spec: &CustomSpec) -> (SceneSet, Vec<Rejection>) {
    let shape = spec.shape;
    let mut set = SceneSet { shape, files: vec![path.to_path_buf()], ..SceneSet::default() };
    let mut rejected = Vec::new();
    let mut frames: Vec<f64> = parsed.rows.iter().map(|r| r.frame).collect();
    frames.sort_by(f64::total_cmp);
    frames.dedup();
    let mut by_frame: HashMap<u64, HashMap<u64, (f32, f32)>> = HashMap::new();
    for r in &parsed.rows {
        by_frame.entry(r.frame.to_bits()).or_default().insert(r.ped.to_bits(), (round4(r.x), round4(r.y)));
    }
    for scene in &parsed.scenes {
        let lo = frames.partition_point(|&f| f < scene.start);
        let hi = frames.partition_point(|&f| f <= scene.end);
        let window = &frames[lo..hi];
        let reject = |reason: String| Rejection { line: scene.line, reason: format!("scene {}: {reason}", scene.id) };
        if window.len() != shape.seq_len() {
            rejected.push(reject(format!(
                "spans {} frames ({}..{}), but obs_len + pred_len is {}",
                window.len(),
                scene.start,
                scene.end,
                shape.seq_len()
            )));
            continue;
        }
        if let Some(step) = spec.frame_step {
            if let Some(w) = window.windows(2).find(|w| !on_step(w[1] - w[0], step)) {
                rejected.push(reject(format!("has a gap: frame {} follows {} (frame_step {step})", w[1], w[0])));
                continue;
            }
        }
        let maps: Vec<&HashMap<u64, (f32, f32)>> = window.iter().map(|f| &by_frame[&f.to_bits()]).collect();
        let in_all = |ped: f64| maps.iter().all(|m| m.contains_key(&ped.to_bits()));
        if !in_all(scene.primary) {
            rejected.push(reject(format!("its primary pedestrian {} is missing in some of its frames", scene.primary)));
            continue;
        }
        let mut others: Vec<f64> =
            maps[0].keys().map(|&b| f64::from_bits(b)).filter(|&p| p != scene.primary && in_all(p)).collect();
        others.sort_by(f64::total_cmp);
        let agents: Vec<f64> = std::iter::once(scene.primary).chain(others).collect();
        set.scenes.push(SceneMeta {
            file: 0,
            start_frame: window[0],
            start_index: lo as u32,
            agents: agents.len() as u32,
            agent_offset: set.ped_ids.len() as u32,
            primary: Some(scene.primary),
        });
        for ped in agents {
            set.ped_ids.push(ped);
            for (t, m) in maps.iter().enumerate() {
                let (x, y) = m[&ped.to_bits()];
                let buffer = if t < shape.obs_len { &mut set.obs } else { &mut set.fut };
                buffer.push(x);
                buffer.push(y);
            }
        }
    }
    (set, rejected)
}

/// What `data check` found in one file.
#[derive(Debug)]
pub struct FileCheck {
    pub path: PathBuf,
    /// Rows read (TrajNet++: track lines).
    pub rows: usize,
    /// Distinct agents among them.
    pub agents: usize,
    /// Scenes the file gives with the spec's lengths, and their agents.
    pub scenes: usize,
    pub scene_agents: usize,
    /// Rows, scene lines and scenes not taken, with their lines, in line order; each agent's gaps
    /// (its consecutive rows more than one frame step apart) are listed too.
    pub rejected: Vec<Rejection>,
    /// The file could not be read at all (missing, empty, unreadable, a broken link).
    pub error: Option<DataError>,
    /// The most consecutive frames any one agent is tracked for (a gap of more than the frame step
    /// ends a track): a window needs `obs_len + pred_len`.
    pub longest_track: usize,
}

/// Reads every file of `entries` by `spec` and says what it holds and what was rejected.
pub fn check_files(entries: &[PathBuf], spec: &CustomSpec) -> Result<Vec<FileCheck>, DataError> {
    let files = list(entries, spec.format)?;
    Ok(files
        .into_iter()
        .map(|entry| match entry {
            Ok(path) => check_file(path, spec),
            Err(problem) => {
                let path = problem_path(&problem).to_path_buf();
                FileCheck { error: Some(problem), ..FileCheck::empty(path) }
            }
        })
        .collect())
}

impl FileCheck {
    fn empty(path: PathBuf) -> FileCheck {
        FileCheck {
            path,
            rows: 0,
            agents: 0,
            scenes: 0,
            scene_agents: 0,
            rejected: Vec::new(),
            error: None,
            longest_track: 0,
        }
    }
}

fn check_file(path: PathBuf, spec: &CustomSpec) -> FileCheck {
    let mut check = FileCheck::empty(path.clone());
    let text = match crate::read_text(&path) {
        Ok(text) => text,
        Err(e) => {
            check.error = Some(e);
            return check;
        }
    };
    let parsed = match parse(&text, &path, spec.format) {
        Ok(parsed) => parsed,
        Err(e) => {
            check.error = Some(e);
            return check;
        }
    };
    check.rows = parsed.rows.len();
    let mut ids: Vec<f64> = parsed.rows.iter().map(|r| r.ped).collect();
    ids.sort_by(f64::total_cmp);
    ids.dedup();
    check.agents = ids.len();
    check.longest_track = longest_track(&parsed.rows, spec.frame_step);
    let mut gaps = gaps(&parsed.rows, spec.frame_step);
    // The text is read once; its rows are scaled and cut as a load does.
    drop(text);
    match read_file(&path, spec) {
        Ok((scenes, rejected)) => {
            check.scenes = scenes.len();
            check.scene_agents = scenes.total_agents();
            check.rejected = rejected;
        }
        Err(e) => check.error = Some(e),
    }
    check.rejected.append(&mut gaps);
    check.rejected.sort_by_key(|r| r.line);
    check
}

/// The most consecutive frames of the file (its distinct frame ids, sorted: the windows' time axis)
/// one agent has rows in, a step of more than `frame_step` (when given) ending a track.
fn longest_track(rows: &[Row], frame_step: Option<f64>) -> usize {
    let mut frames: Vec<f64> = rows.iter().map(|r| r.frame).collect();
    frames.sort_by(f64::total_cmp);
    frames.dedup();
    let index: HashMap<u64, usize> = frames.iter().enumerate().map(|(i, f)| (f.to_bits(), i)).collect();
    let mut by_agent: HashMap<u64, Vec<usize>> = HashMap::new();
    for r in rows {
        by_agent.entry(r.ped.to_bits()).or_default().push(index[&r.frame.to_bits()]);
    }
    let mut longest = 0;
    for track in by_agent.values_mut() {
        track.sort_unstable();
        track.dedup();
        let mut run = 0;
        for (k, &i) in track.iter().enumerate() {
            let follows = k > 0
                && track[k - 1] + 1 == i
                && frame_step.is_none_or(|step| on_step(frames[i] - frames[i - 1], step));
            run = if follows { run + 1 } else { 1 };
            longest = longest.max(run);
        }
    }
    longest
}

/// Each agent's gaps: consecutive rows of one agent more than one step apart. The step is
/// `frame_step`, else the file's most common difference of consecutive distinct frame ids.
fn gaps(rows: &[Row], frame_step: Option<f64>) -> Vec<Rejection> {
    let step = frame_step.or_else(|| {
        let mut frames: Vec<f64> = rows.iter().map(|r| r.frame).collect();
        frames.sort_by(f64::total_cmp);
        frames.dedup();
        let mut counts: HashMap<u64, usize> = HashMap::new();
        for w in frames.windows(2) {
            *counts.entry((w[1] - w[0]).to_bits()).or_default() += 1;
        }
        counts.into_iter().max_by_key(|&(bits, n)| (n, std::cmp::Reverse(bits))).map(|(bits, _)| f64::from_bits(bits))
    });
    let Some(step) = step else { return Vec::new() };
    let mut by_agent: BTreeMap<u64, Vec<&Row>> = BTreeMap::new();
    for r in rows {
        by_agent.entry(r.ped.to_bits()).or_default().push(r);
    }
    let mut out = Vec::new();
    for track in by_agent.values_mut() {
        track.sort_by(|a, b| a.frame.total_cmp(&b.frame));
        for w in track.windows(2) {
            let d = w[1].frame - w[0].frame;
            if d > step && !on_step(d, step) {
                out.push(Rejection {
                    line: w[1].line,
                    reason: format!(
                        "gap: agent {} jumps from frame {} to {} (frame step {step}); no scene spans it",
                        w[1].ped, w[0].frame, w[1].frame
                    ),
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(format: DataFormat, obs: usize, fut: usize) -> CustomSpec {
        CustomSpec { format, shape: Shape::new(obs, fut), frame_step: Some(1.0), scale: 1.0 }
    }

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    /// Two agents over frames 0..n, x = frame, y = agent.
    fn csv(n: usize) -> String {
        let mut text = "frame,agent,x,y\n".to_string();
        for f in 0..n {
            for a in [1, 2] {
                text.push_str(&format!("{f},{a},{f}.0,{a}.0\n"));
            }
        }
        text
    }

    #[test]
    fn csv_windows_take_the_configured_lengths() {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), "a.csv", &csv(7));
        let set = load_files(&[path], &spec(DataFormat::Csv, 3, 2)).unwrap();
        // 7 frames, windows of 5: starts 0, 1, 2.
        assert_eq!((set.len(), set.shape), (3, Shape::new(3, 2)));
        assert_eq!(set.obs(1), &[1.0, 1.0, 2.0, 1.0, 3.0, 1.0, 1.0, 2.0, 2.0, 2.0, 3.0, 2.0]);
        assert_eq!(set.fut(1), &[4.0, 1.0, 5.0, 1.0, 4.0, 2.0, 5.0, 2.0]);
    }

    #[test]
    fn columns_are_found_by_the_header_and_scaled() {
        let dir = tempfile::tempdir().unwrap();
        let text = "y,x,agent,frame,extra\n".to_string()
            + &(0..5).flat_map(|f| [1, 2].map(|a| format!("{a}.0,{f}.0,{a},{f},z\n"))).collect::<String>();
        let path = write(dir.path(), "a.csv", &text);
        let set = load_files(&[path], &CustomSpec { scale: 0.5, ..spec(DataFormat::Csv, 2, 3) }).unwrap();
        assert_eq!(set.len(), 1);
        assert_eq!(&set.obs(0)[..4], &[0.0, 0.5, 0.5, 0.5]);
    }

    #[test]
    fn malformed_rows_are_errors_with_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let cases = [
            ("a.csv", DataFormat::Csv, "frame,agent,x,y\n0,1,0,0\n1,1,nan,0\n", 3, "not finite"),
            ("b.csv", DataFormat::Csv, "frame,agent,x,y\n0,1,0,0\n1,1,0\n", 3, "fields"),
            ("c.csv", DataFormat::Csv, "frame,agent,x\n0,1,0\n", 1, "\"y\""),
            ("d.csv", DataFormat::Csv, "frame,agent,x,y\n0,1,0,0\n0,1,1,1\n", 3, "duplicate"),
            ("e.txt", DataFormat::SocialGan, "0\t1\t0\t0\n1\t1\tabc\t0\n", 2, "\"abc\""),
            ("f.ndjson", DataFormat::Trajnet, "{\"track\": {\"f\": 0, \"p\": 1, \"x\": null, \"y\": 0}}\n", 1, "null"),
            (
                "g.ndjson",
                DataFormat::Trajnet,
                "{\"track\": {\"f\": 0, \"p\": 1, \"x\": 0, \"y\": 0}}\n{oops\n",
                2,
                "JSON",
            ),
        ];
        for (name, format, text, line, word) in cases {
            let path = write(dir.path(), name, text);
            let err = load_files(std::slice::from_ref(&path), &spec(format, 2, 2)).unwrap_err();
            let msg = err.to_string();
            assert!(msg.starts_with(&format!("{}:{line}:", path.display())) && msg.contains(word), "{name}: {msg}");
        }
    }

    fn trajnet(scenes: &[(u32, u32, u32, u32)], frames: u32, agents: &[u32]) -> String {
        let mut text = String::new();
        for &(id, p, s, e) in scenes {
            text.push_str(&format!(
                "{{\"scene\": {{\"id\": {id}, \"p\": {p}, \"s\": {s}, \"e\": {e}, \"fps\": 2.5}}}}\n"
            ));
        }
        for f in 0..frames {
            for &a in agents {
                text.push_str(&format!(
                    "{{\"track\": {{\"f\": {}, \"p\": {a}, \"x\": {f}.5, \"y\": {a}.0}}}}\n",
                    f * 10
                ));
            }
        }
        text
    }

    #[test]
    fn trajnet_scenes_are_taken_as_given_with_their_primary_first() {
        let dir = tempfile::tempdir().unwrap();
        // Scene 0 spans 5 frames (0..40), scene 1 starts at frame 20; scene 2 spans 6 frames: rejected.
        let text = trajnet(&[(0, 7, 0, 40), (1, 3, 20, 60), (2, 3, 0, 50)], 8, &[3, 5, 7]);
        let path = write(dir.path(), "t.ndjson", &text);
        let spec = CustomSpec { frame_step: Some(10.0), ..spec(DataFormat::Trajnet, 2, 3) };
        let checks = check_files(std::slice::from_ref(&path), &spec).unwrap();
        assert_eq!((checks[0].rows, checks[0].agents, checks[0].scenes), (24, 3, 2));
        assert_eq!(checks[0].rejected.len(), 1, "{:?}", checks[0].rejected);
        assert_eq!(checks[0].rejected[0].line, 3);
        assert!(checks[0].rejected[0].reason.contains("6 frames"), "{:?}", checks[0].rejected);
        let err = load_files(std::slice::from_ref(&path), &spec).unwrap_err().to_string();
        assert!(err.starts_with(&format!("{}:3:", path.display())), "{err}");

        let path = write(dir.path(), "u.ndjson", &trajnet(&[(0, 7, 0, 40), (1, 3, 20, 60)], 8, &[3, 5, 7]));
        let set = load_files(&[path], &spec).unwrap();
        assert_eq!(set.ped_ids, vec![7.0, 3.0, 5.0, 3.0, 5.0, 7.0]);
        assert_eq!((set.scenes[0].primary, set.scenes[1].primary), (Some(7.0), Some(3.0)));
        assert_eq!((set.scenes[0].start_index, set.scenes[1].start_index), (0, 2));
        assert_eq!(&set.obs(1)[..4], &[2.5, 3.0, 3.5, 3.0]);
        assert_eq!(&set.fut(1)[..2], &[4.5, 3.0]);
    }

    /// Issue 23, 15: a header naming a column twice is rejected, naming both columns.
    #[test]
    fn a_header_naming_a_column_twice_is_rejected_naming_both() {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), "a.csv", "frame,agent,x,y,X\n0,1,0,0,5\n");
        let err = load_files(std::slice::from_ref(&path), &spec(DataFormat::Csv, 2, 2)).unwrap_err().to_string();
        assert!(err.starts_with(&format!("{}:1:", path.display())) && err.contains("columns 3 and 5"), "{err}");
    }

    /// Issue 23, 15: a dangling or looping link in a folder is an error naming it, for a load (a run)
    /// and for `data check` (which lists it beside the files it read); a FIFO too.
    #[test]
    fn links_that_lead_nowhere_are_errors_naming_them() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "a.csv", &csv(7));
        std::os::unix::fs::symlink(dir.path().join("gone.csv"), dir.path().join("b.csv")).unwrap();
        let err = list_files(&[dir.path().to_path_buf()], DataFormat::Csv).unwrap_err();
        assert!(matches!(&err, DataError::BadLink { path, .. } if path.ends_with("b.csv")), "{err}");
        std::os::unix::fs::symlink("c.csv", dir.path().join("c.csv")).unwrap();
        let checks = check_files(&[dir.path().to_path_buf()], &spec(DataFormat::Csv, 3, 2)).unwrap();
        let errors: Vec<String> = checks.iter().filter_map(|c| c.error.as_ref().map(|e| e.to_string())).collect();
        assert_eq!(checks.len(), 3);
        assert!(
            errors[0].contains("b.csv: is a symbolic link to") && errors[0].contains("does not exist"),
            "{errors:?}"
        );
        assert!(errors[1].contains("c.csv: is a symbolic link in a loop"), "{errors:?}");
        assert_eq!(checks[0].scenes, 3);
        // A link given as the entry itself.
        let err = list_files(&[dir.path().join("c.csv")], DataFormat::Csv).unwrap_err().to_string();
        assert!(err.contains("in a loop"), "{err}");
        let fifo = std::ffi::CString::new(dir.path().join("d.csv").into_os_string().into_encoded_bytes()).unwrap();
        // SAFETY: a valid path.
        assert_eq!(unsafe { libc::mkfifo(fifo.as_ptr(), 0o644) }, 0);
        std::fs::remove_file(dir.path().join("b.csv")).unwrap();
        std::fs::remove_file(dir.path().join("c.csv")).unwrap();
        let err = list_files(&[dir.path().to_path_buf()], DataFormat::Csv).unwrap_err().to_string();
        assert!(err.contains("d.csv: is not a regular file"), "{err}");
    }

    #[test]
    fn check_lists_gaps_duplicates_and_nan_with_their_lines() {
        let dir = tempfile::tempdir().unwrap();
        // Agent 1 misses frame 3 (a gap at line 8); line 10 repeats frame 4 of agent 2; line 11 is NaN.
        let mut text = "frame,agent,x,y\n".to_string();
        for f in 0..6 {
            for a in [1, 2] {
                if !(f == 3 && a == 1) {
                    text.push_str(&format!("{f},{a},{f},{a}\n"));
                }
            }
        }
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        lines.insert(9, "4,2,9,9".into());
        lines.insert(10, "5,3,nan,0".into());
        let path = write(dir.path(), "a.csv", &(lines.join("\n") + "\n"));
        let checks = check_files(&[dir.path().to_path_buf()], &spec(DataFormat::Csv, 2, 1)).unwrap();
        let found: Vec<(usize, &str)> =
            checks[0].rejected.iter().map(|r| (r.line, r.reason.split(':').next().unwrap())).collect();
        assert_eq!(found, vec![(9, "gap"), (11, "x is not finite"), (12, "duplicate")], "{:?}", checks[0].rejected);
        assert_eq!(checks[0].path, path);
    }
}
