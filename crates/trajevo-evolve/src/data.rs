use std::path::Path;

use trajevo_config::Config;
use trajevo_data::{Part, SceneSet, load_split};

use crate::Rng;

/// The fitness scenes of a run: the held-out split's fitness part, with at most
/// `data.max_scenes_per_file` scenes per file, drawn with a seeded shuffle per file (sorted file order),
/// kept in their original order.
pub fn fitness_scenes(config: &Config, root: &Path) -> Result<SceneSet, trajevo_data::DataError> {
    part_scenes(config, root, config.data.fitness_part)
}

/// The held-out split's `part` (the fitness part, or the validation part) with the subsample of
/// `data.max_scenes_per_file` that [`fitness_scenes`] describes.
pub fn part_scenes(config: &Config, root: &Path, part: Part) -> Result<SceneSet, trajevo_data::DataError> {
    let all = load_split(root, config.split(), part)?;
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
