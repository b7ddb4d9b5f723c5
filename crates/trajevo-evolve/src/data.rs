use std::path::Path;

use trajevo_config::{Config, Dataset};
use trajevo_data::{CustomSpec, Part, SceneSet, list_files, load_files, load_split};

use crate::Rng;

/// All scenes of a run's `part`: the held-out split's on the benchmark (from `root`), the files of
/// `data.train` / `data.val` / `data.test` on a custom dataset (read by its format, lengths,
/// frame step and scale).
pub fn load_part(config: &Config, root: &Path, part: Part) -> Result<SceneSet, trajevo_data::DataError> {
    let data = &config.data;
    match data.dataset {
        Dataset::Benchmark => load_split(root, config.split(), part),
        Dataset::Custom => {
            let spec =
                CustomSpec { format: data.format, shape: data.shape(), frame_step: data.frame_step, scale: data.scale };
            let files = list_files(data.part_entries(part), data.format)?;
            let set = load_files(&files, &spec)?;
            if set.is_empty() {
                let path = files.first().cloned().unwrap_or_default();
                return Err(trajevo_data::DataError::Custom {
                    path,
                    message: format!(
                        "data.{part} gives no scene of {} frames with at least 2 agents; `trajevo-rs data check --format {}` says why",
                        data.shape().seq_len(),
                        data.format
                    ),
                });
            }
            Ok(set)
        }
    }
}

/// The fitness scenes of a run: the held-out split's fitness part, with at most
/// `data.max_scenes_per_file` scenes per file, drawn with a seeded shuffle per file (sorted file order),
/// kept in their original order.
pub fn fitness_scenes(config: &Config, root: &Path) -> Result<SceneSet, trajevo_data::DataError> {
    part_scenes(config, root, config.data.fitness_part)
}

/// The held-out split's `part` (the fitness part, or the validation part) with the subsample of
/// `data.max_scenes_per_file` that [`fitness_scenes`] describes.
pub fn part_scenes(config: &Config, root: &Path, part: Part) -> Result<SceneSet, trajevo_data::DataError> {
    let all = load_part(config, root, part)?;
    let Some(cap) = config.data.max_scenes_per_file else { return Ok(all) };
    let mut picked = Vec::new();
    for file in 0..all.files.len() as u32 {
        let mut scenes: Vec<usize> = (0..all.len()).filter(|&s| all.scenes[s].file == file).collect();
        if scenes.len() > cap {
            let mut rng = Rng::new(config.run.seed ^ (u64::from(file) << 32) ^ 0xDA7A);
            rng.shuffle(&mut scenes);
            scenes.truncate(cap);
            scenes.sort_unstable();
        }
        picked.extend(scenes);
    }
    Ok(all.select(&picked))
}
