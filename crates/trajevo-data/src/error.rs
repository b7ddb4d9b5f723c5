use std::path::PathBuf;

/// Everything that can go wrong while reading benchmark data. Messages name the file (and line)
/// and say what to do.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}:{line}: expected 4 tab-separated columns (frame ped_id x y), found {found}")]
    ColumnCount { path: PathBuf, line: usize, found: usize },
    #[error("{path}:{line}: column {column} ({name}) is not a number: {value:?}")]
    NotNumeric { path: PathBuf, line: usize, column: usize, name: &'static str, value: String },
    #[error("{path}:{line}: column {column} ({name}) is not finite: {value:?}")]
    NotFinite { path: PathBuf, line: usize, column: usize, name: &'static str, value: String },
    #[error(
        "{path}:{line}: column {column} ({name}) is {value}, beyond what float32 (a candidate's input) can hold; fix or restore the file (`trajevo-rs data fetch`)"
    )]
    NotFloat32 { path: PathBuf, line: usize, column: usize, name: &'static str, value: String },
    #[error(
        "{path}:{line}: blank line between data rows (a lost row?); the benchmark files have none: restore the file (`trajevo-rs data fetch`) or delete the line"
    )]
    BlankLine { path: PathBuf, line: usize },
    #[error(
        "{dir} lacks {file}, one of the benchmark's files (the split would have fewer scenes); restore it with `trajevo-rs data fetch`, or point --data-dir / TRAJEVO_DATA at a complete copy"
    )]
    MissingFile { dir: PathBuf, file: String },
    #[error("{path}:{line}: pedestrian {ped} appears twice in frame {frame} (first at line {first_line})")]
    DuplicateRow { path: PathBuf, line: usize, first_line: usize, frame: f64, ped: f64 },
    #[error("{path}: no data rows")]
    EmptyFile { path: PathBuf },
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error(
        "{path} is {bytes} bytes, over the {} MiB a data file may have (it is not read); split it at a frame \
         boundary into smaller files (scenes never span files)",
        .max >> 20
    )]
    TooLarge { path: PathBuf, bytes: u64, max: u64 },
    #[error(
        "{path}:{line}: byte {offset} of the file (from 0; 0x{byte:02x}) is not UTF-8; save the file as UTF-8 \
         (e.g. `iconv -f latin1 -t utf-8`)"
    )]
    NotUtf8 { path: PathBuf, line: usize, offset: usize, byte: u8 },
    #[error("{path}: {reason}; fix the link or remove it")]
    BadLink { path: PathBuf, reason: String },
    #[error(
        "data folder {path} does not exist; download the benchmark with `trajevo-rs data fetch`, \
         or point --data-dir / TRAJEVO_DATA at a folder that has it"
    )]
    MissingDir { path: PathBuf },
    #[error("data folder {path} has no .txt files; run `trajevo-rs data check` to see what is missing")]
    EmptyDir { path: PathBuf },
    #[error(transparent)]
    UnknownName(#[from] trajevo_types::UnknownName),
    #[error(
        "the custom dataset has no benchmark folders: its files come from the config's data.train / data.val / data.test"
    )]
    CustomSplit,
    #[error("{path}:{line}: {reason}")]
    Rejected { path: PathBuf, line: usize, reason: String },
    #[error("{path}: {message}")]
    Custom { path: PathBuf, message: String },
    #[error("split sdd has only a test part (it is never trained on), not {0}")]
    SddPart(String),
    #[error("{path}:{line}: bad manifest line (expected `<sha256>  <relative path>`)")]
    BadManifest { path: PathBuf, line: usize },
    #[error("download of {url} failed: {message}")]
    Download { url: String, message: String },
    #[error("checksum mismatch for {path}: expected sha256 {expected}, got {actual}; the file was not kept")]
    Checksum { path: PathBuf, expected: String, actual: String },
}
