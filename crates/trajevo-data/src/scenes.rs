use std::collections::HashMap;
use std::path::{Path, PathBuf};

use trajevo_types::Shape;

use crate::{DataError, Manifest, Part, Row, Split, parse_file};

/// Fewest agents a window needs to be kept (Social-GAN's `num_peds > min_ped` with `min_ped = 1`).
const MIN_AGENTS: usize = 2;

/// Where one scene's agents sit in the flat buffers of its [`SceneSet`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneMeta {
    /// Index into [`SceneSet::files`].
    pub file: u32,
    /// Frame id of the window's first frame.
    pub start_frame: f64,
    /// Position of that frame among the file's distinct frame ids: scenes of one file whose
    /// `start_index` differ by less than [`SEQ_LEN`] share frames (one's observations are the
    /// other's future).
    pub start_index: u32,
    /// Agents of the scene (≥ 2).
    pub agents: u32,
    /// Index of the scene's first agent in the flat buffers.
    pub agent_offset: u32,
    /// The scene's primary pedestrian, where the format names one (TrajNet++): its first agent.
    pub primary: Option<f64>,
}

/// All scenes of a split, in flat buffers: agent `a` (over all scenes) has observations
/// `obs[a*16 .. a*16+16]` (`[8, 2]`) and future `fut[a*24 .. a*24+24]` (`[12, 2]`), so the whole split's
/// observations form one contiguous `[agents, 8, 2]` float32 array. (The sizes are those of
/// [`SceneSet::shape`]: 8 and 12 on the benchmark, the config's own lengths on a custom dataset.)
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SceneSet {
    /// Observed and predicted frames of every scene of the set.
    pub shape: Shape,
    pub files: Vec<PathBuf>,
    pub scenes: Vec<SceneMeta>,
    pub obs: Vec<f32>,
    pub fut: Vec<f32>,
    /// Pedestrian id of each agent, in the file's ascending order within a scene.
    pub ped_ids: Vec<f64>,
}

impl SceneSet {
    pub fn len(&self) -> usize {
        self.scenes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.scenes.is_empty()
    }

    pub fn total_agents(&self) -> usize {
        self.ped_ids.len()
    }

    /// Observations of scene `s`, `[agents, 8, 2]` row-major.
    pub fn obs(&self, s: usize) -> &[f32] {
        let m = self.scenes[s];
        let per = self.shape.obs_floats();
        let start = m.agent_offset as usize * per;
        &self.obs[start..start + m.agents as usize * per]
    }

    /// Ground-truth future of scene `s`, `[agents, 12, 2]` row-major.
    pub fn fut(&self, s: usize) -> &[f32] {
        let m = self.scenes[s];
        let per = self.shape.fut_floats();
        let start = m.agent_offset as usize * per;
        &self.fut[start..start + m.agents as usize * per]
    }

    pub fn agent_counts(&self) -> Vec<u32> {
        self.scenes.iter().map(|m| m.agents).collect()
    }

    /// Each scene's (file, start index): what the evaluator needs to deliver overlapping scenes in
    /// time order.
    pub fn origins(&self) -> Vec<(u32, u32)> {
        self.scenes.iter().map(|m| (m.file, m.start_index)).collect()
    }

    /// Appends `other`'s files and scenes after this set's (of the same shape; an empty set takes
    /// `other`'s).
    pub fn append(&mut self, other: SceneSet) {
        if self.scenes.is_empty() && self.files.is_empty() {
            self.shape = other.shape;
        }
        assert_eq!(self.shape, other.shape, "scene sets of one shape only");
        let file_base = self.files.len() as u32;
        let agent_base = self.total_agents() as u32;
        self.files.extend(other.files);
        self.scenes.extend(other.scenes.into_iter().map(|m| SceneMeta {
            file: m.file + file_base,
            agent_offset: m.agent_offset + agent_base,
            ..m
        }));
        self.obs.extend(other.obs);
        self.fut.extend(other.fut);
        self.ped_ids.extend(other.ped_ids);
    }

    /// The scenes at `indices` (in that order), as a new set.
    pub fn select(&self, indices: &[usize]) -> SceneSet {
        let mut out = SceneSet { shape: self.shape, files: self.files.clone(), ..SceneSet::default() };
        for &s in indices {
            let m = self.scenes[s];
            out.scenes.push(SceneMeta { agent_offset: out.ped_ids.len() as u32, ..m });
            out.obs.extend_from_slice(self.obs(s));
            out.fut.extend_from_slice(self.fut(s));
            let a = m.agent_offset as usize;
            out.ped_ids.extend_from_slice(&self.ped_ids[a..a + m.agents as usize]);
        }
        out
    }
}

/// Social-GAN rounds every value to 4 decimals (numpy's `around`: half to even) before float32.
pub(crate) fn round4(v: f64) -> f32 {
    ((v * 1e4).round_ties_even() / 1e4) as f32
}

/// Cuts one file's rows into scenes by the Social-GAN `TrajectoryDataset` rule: windows of 20
/// consecutive *unique* frame ids stepping by one; the agents of a window are those with a row in all
/// 20 frames, in ascending id order; a window is kept when it has at least 2 agents.
pub fn build_scenes(rows: &[Row], path: &Path) -> Result<SceneSet, DataError> {
    build_windows(rows, path, Shape::ETH_UCY, None)
}

/// [`build_scenes`] with windows of `shape.seq_len()` frames; with a `frame_step`, a window whose
/// consecutive frame ids do not differ by exactly that step spans a gap in the recording and is
/// not kept (without one, as Social-GAN does, any gap counts as one step).
pub fn build_windows(rows: &[Row], path: &Path, shape: Shape, frame_step: Option<f64>) -> Result<SceneSet, DataError> {
    let (seq_len, obs_len) = (shape.seq_len(), shape.obs_len);
    let mut frames: Vec<f64> = rows.iter().map(|r| r.frame).collect();
    frames.sort_by(f64::total_cmp);
    frames.dedup();
    let frame_index: HashMap<u64, usize> = frames.iter().enumerate().map(|(i, f)| (f.to_bits(), i)).collect();

    // Per frame: (ped, x, y) sorted by ped. A duplicate (frame, ped) is ambiguous data: reject it.
    let mut by_frame: Vec<Vec<(f64, f32, f32)>> = vec![Vec::new(); frames.len()];
    let mut seen: HashMap<(u64, u64), usize> = HashMap::with_capacity(rows.len());
    for r in rows {
        if let Some(&first_line) = seen.get(&(r.frame.to_bits(), r.ped.to_bits())) {
            return Err(DataError::DuplicateRow {
                path: path.to_path_buf(),
                line: r.line,
                first_line,
                frame: r.frame,
                ped: r.ped,
            });
        }
        seen.insert((r.frame.to_bits(), r.ped.to_bits()), r.line);
        by_frame[frame_index[&r.frame.to_bits()]].push((r.ped, round4(r.x), round4(r.y)));
    }
    for list in &mut by_frame {
        list.sort_by(|a, b| a.0.total_cmp(&b.0));
    }

    let mut set = SceneSet { shape, files: vec![path.to_path_buf()], ..SceneSet::default() };
    if frames.len() < seq_len {
        return Ok(set);
    }
    for start in 0..=frames.len() - seq_len {
        if let Some(step) = frame_step {
            if frames[start..start + seq_len].windows(2).any(|w| !on_step(w[1] - w[0], step)) {
                continue;
            }
        }
        let window = &by_frame[start..start + seq_len];
        // Candidates are the first frame's agents; keep those found in every other frame.
        let mut tracks: Vec<(f64, Vec<(f32, f32)>)> = Vec::new();
        'agent: for &(ped, x, y) in &window[0] {
            let mut track = Vec::with_capacity(seq_len);
            track.push((x, y));
            for frame in &window[1..] {
                match frame.binary_search_by(|e| e.0.total_cmp(&ped)) {
                    Ok(i) => track.push((frame[i].1, frame[i].2)),
                    Err(_) => continue 'agent,
                }
            }
            tracks.push((ped, track));
        }
        if tracks.len() < MIN_AGENTS {
            continue;
        }
        set.scenes.push(SceneMeta {
            file: 0,
            start_frame: frames[start],
            start_index: start as u32,
            agents: tracks.len() as u32,
            agent_offset: set.ped_ids.len() as u32,
            primary: None,
        });
        for (ped, track) in tracks {
            set.ped_ids.push(ped);
            for (t, &(x, y)) in track.iter().enumerate() {
                let buffer = if t < obs_len { &mut set.obs } else { &mut set.fut };
                buffer.push(x);
                buffer.push(y);
            }
        }
    }
    Ok(set)
}

/// Two frame ids `difference` apart are one `step` apart (up to float noise in the ids).
pub(crate) fn on_step(difference: f64, step: f64) -> bool {
    (difference - step).abs() <= 1e-6 * step.abs().max(1.0)
}

/// The folder holding a split's part: `eth_ucy/<split>/<part>` or `sdd/test`.
pub fn split_dir(root: &Path, split: Split, part: Part) -> Result<PathBuf, DataError> {
    match split {
        Split::Sdd if part != Part::Test => Err(DataError::SddPart(part.to_string())),
        Split::Sdd => Ok(root.join("sdd").join("test")),
        Split::Custom => Err(DataError::CustomSplit),
        _ => Ok(root.join("eth_ucy").join(split.name()).join(part.name())),
    }
}

/// Loads every `.txt` file of a split's part, in sorted file-name order, into one [`SceneSet`].
pub fn load_split(root: &Path, split: Split, part: Part) -> Result<SceneSet, DataError> {
    let dir = split_dir(root, split, part)?;
    if !dir.is_dir() {
        return Err(DataError::MissingDir { path: dir });
    }
    let entries = std::fs::read_dir(&dir).map_err(|source| DataError::Io { path: dir.clone(), source })?;
    let mut files = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| DataError::Io { path: dir.clone(), source })?;
        let path = entry.path();
        if path.extension().is_some_and(|e| e == "txt") && path.is_file() {
            files.push(path);
        }
    }
    if files.is_empty() {
        return Err(DataError::EmptyDir { path: dir });
    }
    check_complete(root, &dir, &files)?;
    files.sort();
    let mut set = SceneSet::default();
    for path in files {
        let rows = parse_file(&path)?;
        set.append(build_scenes(&rows, &path)?);
    }
    Ok(set)
}

/// A folder holding benchmark files (names the checksum manifest lists) must hold all of them: one
/// missing would quietly shrink the split. Folders of other files are taken as they are.
fn check_complete(root: &Path, dir: &Path, files: &[PathBuf]) -> Result<(), DataError> {
    let Ok(rel) = dir.strip_prefix(root) else { return Ok(()) };
    let prefix = format!("{}/", rel.to_string_lossy());
    let listed: Vec<String> = Manifest::builtin()
        .entries
        .into_iter()
        .filter_map(|e| e.path.strip_prefix(&prefix).filter(|name| !name.contains('/')).map(str::to_string))
        .collect();
    let present: Vec<String> =
        files.iter().filter_map(|f| f.file_name()).map(|n| n.to_string_lossy().into_owned()).collect();
    if !present.iter().any(|p| listed.contains(p)) {
        return Ok(());
    }
    match listed.into_iter().find(|name| !present.contains(name)) {
        Some(file) => Err(DataError::MissingFile { dir: dir.to_path_buf(), file }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parse_str;

    /// `peds` = (ped, first frame index, frame count), frames 10 apart, x = frame index.
    fn file(peds: &[(u32, usize, usize)]) -> String {
        let mut text = String::new();
        for &(ped, first, count) in peds {
            for f in first..first + count {
                text.push_str(&format!("{}\t{ped}.0\t{}.0\t{}.5\n", f * 10, f, ped));
            }
        }
        text
    }

    fn scenes(text: &str) -> SceneSet {
        build_scenes(&parse_str(text, Path::new("f.txt")).unwrap(), Path::new("f.txt")).unwrap()
    }

    #[test]
    fn window_needs_two_agents_in_all_twenty_frames() {
        // Two peds over frames 0..21 → windows starting at 0, 1, 2. Ped 3 is too short to count.
        let set = scenes(&file(&[(1, 0, 22), (2, 0, 22), (3, 5, 10)]));
        assert_eq!(set.len(), 3);
        assert!(set.scenes.iter().all(|m| m.agents == 2));
        assert_eq!(set.scenes[1].start_frame, 10.0);
        // Scene 1, agent 0: observed x = 1..8, future x = 9..20.
        assert_eq!(set.obs(1)[0], 1.0);
        assert_eq!(set.obs(1)[1], 1.5);
        assert_eq!(set.fut(1)[0], 9.0);
        assert_eq!(set.fut(1)[22], 20.0);
    }

    #[test]
    fn single_agent_windows_are_dropped() {
        let set = scenes(&file(&[(1, 0, 30), (2, 0, 20)]));
        assert_eq!(set.len(), 1);
    }

    #[test]
    fn agents_are_in_ascending_id_order() {
        let set = scenes(&file(&[(9, 0, 20), (2, 0, 20), (5, 0, 20)]));
        assert_eq!(set.ped_ids, vec![2.0, 5.0, 9.0]);
        assert_eq!(set.obs(0)[1], 2.5);
    }

    #[test]
    fn gaps_in_frame_ids_count_as_one_step() {
        // Frames 0, 10, ..., 190 then a gap to 1000: the window still spans 20 unique frames.
        let mut text = file(&[(1, 0, 19), (2, 0, 19)]);
        text.push_str("1000\t1.0\t5.0\t5.0\n1000\t2.0\t6.0\t6.0\n");
        let set = scenes(&text);
        assert_eq!(set.len(), 1);
        assert_eq!(set.fut(0)[22], 5.0);
    }

    #[test]
    fn rounds_to_four_decimals() {
        let mut text = file(&[(1, 0, 20), (2, 0, 20)]);
        text = text.replacen("0.0\t1.5", "0.123456\t1.5", 1);
        let set = scenes(&text);
        assert_eq!(set.obs(0)[0], 0.1235f32);
    }

    #[test]
    fn duplicate_row_is_an_error() {
        let mut text = file(&[(1, 0, 20), (2, 0, 20)]);
        text.push_str("50\t1.0\t0\t0\n");
        let err = build_scenes(&parse_str(&text, Path::new("f.txt")).unwrap(), Path::new("f.txt")).unwrap_err();
        assert!(matches!(err, DataError::DuplicateRow { line: 41, first_line: 6, .. }), "{err:?}");
    }

    #[test]
    fn select_and_append_keep_offsets_consistent() {
        let a = scenes(&file(&[(1, 0, 22), (2, 0, 22)]));
        let mut b = a.clone();
        b.append(a.clone());
        assert_eq!(b.len(), 6);
        assert_eq!(b.scenes[3].file, 1);
        assert_eq!(b.obs(3), a.obs(0));
        let picked = b.select(&[5, 0]);
        assert_eq!(picked.obs(0), a.obs(2));
        assert_eq!(picked.fut(1), a.fut(0));
        assert_eq!(picked.scenes[1].agent_offset, 2);
    }

    #[test]
    fn missing_and_empty_folders_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let err = load_split(dir.path(), Split::Zara1, Part::Test).unwrap_err();
        assert!(matches!(err, DataError::MissingDir { .. }));
        assert!(err.to_string().contains("trajevo-rs data fetch"), "{err}");
        std::fs::create_dir_all(dir.path().join("eth_ucy/zara1/test")).unwrap();
        let err = load_split(dir.path(), Split::Zara1, Part::Test).unwrap_err();
        assert!(matches!(err, DataError::EmptyDir { .. }), "{err:?}");
        assert!(matches!(load_split(dir.path(), Split::Sdd, Part::Train), Err(DataError::SddPart(_))));
    }

    /// Issue 16, 9: a benchmark folder with one of its files missing is an error, not a smaller set.
    #[test]
    fn a_missing_benchmark_file_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let part = dir.path().join("eth_ucy/eth/val");
        std::fs::create_dir_all(&part).unwrap();
        let listed: Vec<String> = crate::Manifest::builtin()
            .entries
            .into_iter()
            .filter_map(|e| e.path.strip_prefix("eth_ucy/eth/val/").map(str::to_string))
            .collect();
        assert!(listed.len() > 2, "{listed:?}");
        for name in &listed[1..] {
            std::fs::write(part.join(name), file(&[(1, 0, 20), (2, 0, 20)])).unwrap();
        }
        assert!(load_split(dir.path(), Split::Eth, Part::Val).is_err_and(|e| e.to_string().contains(&listed[0])));
        std::fs::write(part.join(&listed[0]), file(&[(1, 0, 20), (2, 0, 20)])).unwrap();
        assert_eq!(load_split(dir.path(), Split::Eth, Part::Val).unwrap().len(), listed.len());
    }

    #[test]
    fn malformed_file_in_a_split_names_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let part = dir.path().join("eth_ucy/eth/val");
        std::fs::create_dir_all(&part).unwrap();
        std::fs::write(part.join("a.txt"), file(&[(1, 0, 20), (2, 0, 20)])).unwrap();
        std::fs::write(part.join("b.txt"), "10\t1\t2\t3\n20\t1\tx\t3\n").unwrap();
        let err = load_split(dir.path(), Split::Eth, Part::Val).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("b.txt:2:") && msg.contains("\"x\""), "{msg}");
    }
}
