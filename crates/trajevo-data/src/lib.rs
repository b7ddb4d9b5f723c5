//! Benchmark data for trajevo-rs: the ETH-UCY leave-one-out splits and the SDD test scenes.
//!
//! [`parse_file`] reads one Social-GAN text file (`frame ped_id x y`, tab-separated) into [`Row`]s;
//! [`build_scenes`] cuts it into 20-frame windows by the Social-GAN `TrajectoryDataset` rule;
//! [`load_split`] does both for every file of a [`Split`] × [`Part`] and returns a [`SceneSet`]: all
//! scenes of the split in flat, contiguous buffers (observations and futures kept apart, so the future
//! can stay in the scoring process). [`Manifest`] verifies a data folder against the committed
//! checksums, and [`fetch`] downloads the files from the pinned public copy. [`scene_group`] names the
//! scene a file was recorded in; [`SceneSet::groups`] lists a set's scenes by scene. Datasets of
//! one's own (Social-GAN text, TrajNet++ ndjson, CSV; any observed and predicted lengths) are read
//! by [`load_files`] and checked by [`check_files`].

pub use custom::{CustomSpec, FileCheck, Rejection, check_files, list_files, load_files};
pub use error::DataError;
pub use fetch::{FetchEvent, FetchReport, fetch};
pub use groups::{ETH_UCY_GROUPS, SceneGroup, scene_group};
pub use manifest::{FileStatus, Manifest, ManifestEntry, sha256_file};
pub use parse::{MAX_DATA_FILE_BYTES, Row, parse_file, parse_str, read_text};
pub use scenes::{SceneMeta, SceneSet, build_scenes, build_windows, load_split, split_dir};
// The vocabulary lives in trajevo-types; these paths keep working.
pub use trajevo_types::{DataFormat, FUT_LEN, OBS_LEN, Part, SEQ_LEN, Shape, Split, UnknownName};

mod custom;
mod error;
mod fetch;
mod groups;
mod manifest;
mod parse;
mod scenes;
