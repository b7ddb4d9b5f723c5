//! Which scene (recording location) each data file belongs to, and a [`SceneSet`]'s scenes by scene.
//!
//! The leave-one-out protocol holds one ETH-UCY scene out; a fitness part is the windows of the other
//! scenes' files. Fitness pooled over those windows weighs each scene by its window count. To weigh
//! scenes otherwise (issue 17), the windows have to be told apart by scene: [`scene_group`] names the
//! group of a file, [`SceneSet::groups`] lists a set's scene indices per group. The choices are in
//! `docs/protocol.md` ("Scene groups").

use std::path::Path;

use crate::SceneSet;

/// The ETH-UCY groups, in the order [`SceneSet::groups`] lists them: the five scenes a split can hold
/// out, then `zara3` (a third Zara recording that is only ever in training parts).
pub const ETH_UCY_GROUPS: [&str; 6] = ["eth", "hotel", "univ", "zara1", "zara2", "zara3"];

/// The Stanford Drone Dataset's locations (file `<location>_<video>.txt`).
const SDD_LOCATIONS: [&str; 8] = ["bookstore", "coupa", "deathCircle", "gates", "hyang", "little", "nexus", "quad"];

/// The scene group of a data file, from its name (`biwi_hotel_train.txt` → `hotel`):
///
/// - ETH-UCY: `biwi_eth` → `eth`, `biwi_hotel` → `hotel`, `students001`, `students003` and
///   `uni_examples` → `univ`, `crowds_zara01` → `zara1`, `crowds_zara02` → `zara2`, `crowds_zara03` →
///   `zara3`; a `_train` / `_val` suffix is ignored;
/// - SDD: `<location>_<video>` → `sdd-<location>` (`deathCircle_3` → `sdd-deathCircle`);
/// - any other file is a group of its own, named by its stem (without `_train` / `_val`), so a folder
///   of one's own files still has groups, one per file.
pub fn scene_group(path: &Path) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let base = stem.strip_suffix("_train").or_else(|| stem.strip_suffix("_val")).unwrap_or(&stem);
    let known = match base {
        "biwi_eth" => Some("eth"),
        "biwi_hotel" => Some("hotel"),
        "students001" | "students003" | "uni_examples" => Some("univ"),
        "crowds_zara01" => Some("zara1"),
        "crowds_zara02" => Some("zara2"),
        "crowds_zara03" => Some("zara3"),
        _ => None,
    };
    if let Some(group) = known {
        return group.to_string();
    }
    if let Some((location, video)) = base.rsplit_once('_') {
        if SDD_LOCATIONS.contains(&location) && !video.is_empty() && video.bytes().all(|b| b.is_ascii_digit()) {
            return format!("sdd-{location}");
        }
    }
    base.to_string()
}

/// One group's scenes in a [`SceneSet`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SceneGroup {
    /// The group's name ([`scene_group`]).
    pub name: String,
    /// Indices into the set's scenes, ascending.
    pub scenes: Vec<usize>,
}

impl SceneSet {
    /// The set's scenes by [`scene_group`] of their file: groups in a fixed order (those of
    /// [`ETH_UCY_GROUPS`] in that order, then any other by name), each with its scene indices in
    /// ascending order. Groups without scenes are left out; every scene is in exactly one group.
    pub fn groups(&self) -> Vec<SceneGroup> {
        let file_groups: Vec<String> = self.files.iter().map(|f| scene_group(f)).collect();
        let mut groups: Vec<SceneGroup> = Vec::new();
        for (s, meta) in self.scenes.iter().enumerate() {
            let name = &file_groups[meta.file as usize];
            match groups.iter_mut().find(|g| &g.name == name) {
                Some(g) => g.scenes.push(s),
                None => groups.push(SceneGroup { name: name.clone(), scenes: vec![s] }),
            }
        }
        let rank = |name: &str| ETH_UCY_GROUPS.iter().position(|g| *g == name).unwrap_or(ETH_UCY_GROUPS.len());
        groups.sort_by(|a, b| rank(&a.name).cmp(&rank(&b.name)).then_with(|| a.name.cmp(&b.name)));
        groups
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;
    use crate::{SceneMeta, Split};

    #[test]
    fn every_benchmark_file_has_its_scene() {
        let cases = [
            ("eth_ucy/eth/test/biwi_eth.txt", "eth"),
            ("eth_ucy/hotel/train/biwi_eth_train.txt", "eth"),
            ("eth_ucy/zara1/val/biwi_eth_val.txt", "eth"),
            ("eth_ucy/eth/train/biwi_hotel_train.txt", "hotel"),
            ("eth_ucy/hotel/test/biwi_hotel.txt", "hotel"),
            ("eth_ucy/univ/test/students001.txt", "univ"),
            ("eth_ucy/univ/test/students003.txt", "univ"),
            ("eth_ucy/eth/train/students003_train.txt", "univ"),
            ("eth_ucy/eth/train/uni_examples_train.txt", "univ"),
            ("eth_ucy/zara1/test/crowds_zara01.txt", "zara1"),
            ("eth_ucy/eth/val/crowds_zara01_val.txt", "zara1"),
            ("eth_ucy/zara2/test/crowds_zara02.txt", "zara2"),
            ("eth_ucy/zara1/train/crowds_zara02_train.txt", "zara2"),
            ("eth_ucy/zara1/train/crowds_zara03_train.txt", "zara3"),
            ("sdd/test/deathCircle_3.txt", "sdd-deathCircle"),
            ("sdd/test/bookstore_0.txt", "sdd-bookstore"),
            ("mine/corridor_train.txt", "corridor"),
            ("mine/gates_west.txt", "gates_west"),
        ];
        for (path, group) in cases {
            assert_eq!(scene_group(Path::new(path)), group, "{path}");
        }
    }

    /// Every held-out scene's test files are of that scene, and no fitness part of a split holds a
    /// file of the scene it holds out, but one: the benchmark's univ split trains on `uni_examples`,
    /// recorded at the univ location (documented in docs/protocol.md).
    #[test]
    fn the_manifest_files_group_by_the_split_they_hold_out() {
        let manifest = crate::Manifest::builtin();
        let mut seen = 0;
        for split in Split::ETH_UCY {
            for entry in &manifest.entries {
                let Some(rest) = entry.path.strip_prefix(&format!("eth_ucy/{}/", split.name())) else { continue };
                let group = scene_group(Path::new(rest));
                if rest.starts_with("test/") {
                    assert_eq!(group, split.name(), "{}", entry.path);
                } else if rest.contains("uni_examples") {
                    assert_eq!(group, "univ", "{}", entry.path);
                } else {
                    assert_ne!(group, split.name(), "{}", entry.path);
                    assert!(ETH_UCY_GROUPS.contains(&group.as_str()), "{}", entry.path);
                }
                seen += 1;
            }
        }
        // 7 train + 7 val files per split but univ's 6 + 6 (its 2 students files are its test), 1 test
        // file per split but univ's 2.
        assert_eq!(seen, 4 * 14 + 12 + 6);
    }

    fn set(files: &[&str], scene_files: &[u32]) -> SceneSet {
        SceneSet {
            files: files.iter().map(PathBuf::from).collect(),
            scenes: scene_files
                .iter()
                .map(|&file| SceneMeta {
                    file,
                    start_frame: 0.0,
                    start_index: 0,
                    agents: 2,
                    agent_offset: 0,
                    primary: None,
                })
                .collect(),
            ..SceneSet::default()
        }
    }

    #[test]
    fn groups_list_indices_in_a_fixed_order() {
        // Sorted file order (as load_split reads them) puts zara before univ; groups are in ETH_UCY order.
        let files = [
            "biwi_hotel_train.txt",
            "crowds_zara02_train.txt",
            "crowds_zara03_train.txt",
            "mine.txt",
            "students001_train.txt",
            "uni_examples_train.txt",
            "another.txt",
        ];
        let groups = set(&files, &[0, 0, 1, 2, 4, 4, 5, 3, 6, 1]).groups();
        let got: Vec<(&str, Vec<usize>)> = groups.iter().map(|g| (g.name.as_str(), g.scenes.clone())).collect();
        assert_eq!(
            got,
            [
                ("hotel", vec![0, 1]),
                ("univ", vec![4, 5, 6]),
                ("zara2", vec![2, 9]),
                ("zara3", vec![3]),
                ("another", vec![8]),
                ("mine", vec![7]),
            ]
        );
    }

    #[test]
    fn files_without_scenes_make_no_group() {
        let groups = set(&["biwi_eth.txt", "biwi_hotel.txt"], &[1, 1]).groups();
        assert_eq!(groups, [SceneGroup { name: "hotel".into(), scenes: vec![0, 1] }]);
        assert!(SceneSet::default().groups().is_empty());
    }
}
