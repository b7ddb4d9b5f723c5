use std::io::Read;
use std::path::Path;

use crate::DataError;

/// The largest data file read (benchmark or one's own): the largest benchmark file is under 1 MiB, and
/// a file's rows take about three times its size in memory. A larger file is refused from its
/// metadata, before any of it is read, and reading stops past this many bytes whatever the metadata
/// said (a file that grows, a special file).
pub const MAX_DATA_FILE_BYTES: u64 = 256 << 20;

/// A data file's text, read with a bounded reader: [`DataError::TooLarge`] over
/// [`MAX_DATA_FILE_BYTES`], [`DataError::NotUtf8`] (with the line and the byte offset) for bytes that
/// are not UTF-8, [`DataError::Io`] (with the OS error) for a file that cannot be read.
pub fn read_text(path: &Path) -> Result<String, DataError> {
    let io = |source| DataError::Io { path: path.to_path_buf(), source };
    let file = std::fs::File::open(path).map_err(io)?;
    let bytes = file.metadata().map_err(io)?.len();
    let too_large = |bytes| DataError::TooLarge { path: path.to_path_buf(), bytes, max: MAX_DATA_FILE_BYTES };
    if bytes > MAX_DATA_FILE_BYTES {
        return Err(too_large(bytes));
    }
    let mut data = Vec::with_capacity(bytes as usize);
    file.take(MAX_DATA_FILE_BYTES + 1).read_to_end(&mut data).map_err(io)?;
    if data.len() as u64 > MAX_DATA_FILE_BYTES {
        return Err(too_large(data.len() as u64));
    }
    String::from_utf8(data).map_err(|e| {
        let offset = e.utf8_error().valid_up_to();
        let bytes = e.as_bytes();
        let line = 1 + bytes[..offset].iter().filter(|&&b| b == b'\n').count();
        DataError::NotUtf8 { path: path.to_path_buf(), line, offset, byte: bytes[offset] }
    })
}

/// One observation: pedestrian `ped` at (`x`, `y`) in `frame`. `line` is 1-based, for error messages.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub frame: f64,
    pub ped: f64,
    pub x: f64,
    pub y: f64,
    pub line: usize,
}

const COLUMNS: [&str; 4] = ["frame", "ped_id", "x", "y"];

/// Reads a Social-GAN text file: four whitespace-separated (normally tab) numeric columns
/// `frame ped_id x y` per line. Blank lines at the end are allowed; a blank line between rows (a
/// row lost) and anything else malformed is an error naming the file and line. Positions must fit
/// float32, the type candidates get them in.
pub fn parse_file(path: &Path) -> Result<Vec<Row>, DataError> {
    parse_str(&read_text(path)?, path)
}

/// [`parse_file`] on text already in memory; `path` is only used in messages.
pub fn parse_str(text: &str, path: &Path) -> Result<Vec<Row>, DataError> {
    let mut rows = Vec::new();
    let mut blank = None;
    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        if raw.trim().is_empty() {
            blank = blank.or(Some(line));
            continue;
        }
        if let Some(line) = blank {
            return Err(DataError::BlankLine { path: path.to_path_buf(), line });
        }
        let fields: Vec<&str> = raw.split_whitespace().collect();
        if fields.len() != COLUMNS.len() {
            return Err(DataError::ColumnCount { path: path.to_path_buf(), line, found: fields.len() });
        }
        let mut values = [0.0f64; 4];
        for (column, (field, value)) in fields.iter().zip(values.iter_mut()).enumerate() {
            let parsed: f64 = field.parse().map_err(|_| DataError::NotNumeric {
                path: path.to_path_buf(),
                line,
                column: column + 1,
                name: COLUMNS[column],
                value: field.to_string(),
            })?;
            if !parsed.is_finite() {
                return Err(DataError::NotFinite {
                    path: path.to_path_buf(),
                    line,
                    column: column + 1,
                    name: COLUMNS[column],
                    value: field.to_string(),
                });
            }
            // x and y reach candidates as float32: a value it cannot hold is the data's fault.
            if column >= 2 && !(parsed as f32).is_finite() {
                return Err(DataError::NotFloat32 {
                    path: path.to_path_buf(),
                    line,
                    column: column + 1,
                    name: COLUMNS[column],
                    value: field.to_string(),
                });
            }
            *value = parsed;
        }
        let [frame, ped, x, y] = values;
        rows.push(Row { frame, ped, x, y, line });
    }
    if rows.is_empty() {
        return Err(DataError::EmptyFile { path: path.to_path_buf() });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Vec<Row>, DataError> {
        parse_str(text, Path::new("t.txt"))
    }

    #[test]
    fn reads_tabs_and_tolerates_blank_lines_at_the_end() {
        let rows = parse("10\t1.0\t8.46\t3.59\n20\t2.0\t-1.5\t0\n\n \n").unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1], Row { frame: 20.0, ped: 2.0, x: -1.5, y: 0.0, line: 2 });
    }

    /// Issue 16, 9: a blank line between rows is a row lost, not nothing.
    #[test]
    fn a_blank_line_between_rows_is_an_error_with_its_line() {
        let err = parse("10\t1.0\t8.46\t3.59\n\t\n20\t2.0\t-1.5\t0\n").unwrap_err();
        let msg = err.to_string();
        assert!(msg.starts_with("t.txt:2:") && msg.contains("blank"), "{msg}");
    }

    /// Issue 16, 5: values are handed to candidates as float32; one that float32 cannot hold is the
    /// data's fault, said with its file and line.
    #[test]
    fn values_beyond_float32_are_rejected_with_their_line() {
        for bad in ["1e300", "-3.5e38", "4e38"] {
            let err = parse(&format!("10\t1\t2\t3\n20\t1\t{bad}\t3\n")).unwrap_err();
            let msg = err.to_string();
            assert!(msg.starts_with("t.txt:2:") && msg.contains("float32") && msg.contains(bad), "{bad}: {msg}");
        }
        assert!(parse("10\t1\t3.0e38\t3\n").is_ok());
    }

    #[test]
    fn wrong_column_count_names_line() {
        let err = parse("10\t1\t2\t3\n10\t1\t2\n").unwrap_err();
        assert!(matches!(err, DataError::ColumnCount { line: 2, found: 3, .. }), "{err:?}");
        assert!(err.to_string().starts_with("t.txt:2:"), "{err}");
    }

    #[test]
    fn non_numeric_field_names_column() {
        let err = parse("10\t1\tabc\t3\n").unwrap_err();
        assert!(matches!(err, DataError::NotNumeric { line: 1, column: 3, name: "x", .. }), "{err:?}");
        assert!(err.to_string().contains("\"abc\""), "{err}");
    }

    #[test]
    fn nan_and_inf_are_rejected() {
        for bad in ["nan", "inf", "-inf", "NaN"] {
            let err = parse(&format!("10\t1\t2\t{bad}\n")).unwrap_err();
            assert!(matches!(err, DataError::NotFinite { column: 4, .. }), "{bad}: {err:?}");
        }
    }

    /// Issue 23, 15: bytes that are not UTF-8 are named with their line and offset.
    #[test]
    fn a_file_that_is_not_utf8_names_its_line_and_byte() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.txt");
        std::fs::write(&path, b"10\t1\t2\t3\n20\t1\t2\xe9\t3\n").unwrap();
        match parse_file(&path) {
            Err(e @ DataError::NotUtf8 { line: 2, offset: 15, byte: 0xe9, .. }) => {
                assert!(e.to_string().starts_with(&format!("{}:2: byte 15", path.display())), "{e}")
            }
            other => panic!("{other:?}"),
        }
    }

    /// A file over the limit is refused from its size, before it is read (a sparse file: no disk).
    #[test]
    fn a_file_over_the_limit_is_refused_unread() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big.txt");
        std::fs::File::create(&path).unwrap().set_len(MAX_DATA_FILE_BYTES + 1).unwrap();
        match read_text(&path) {
            Err(e @ DataError::TooLarge { .. }) => assert!(e.to_string().contains("256 MiB"), "{e}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn empty_file_is_an_error() {
        assert!(matches!(parse(""), Err(DataError::EmptyFile { .. })));
        assert!(matches!(parse("\n \n"), Err(DataError::EmptyFile { .. })));
    }
}

#[cfg(test)]
mod properties {
    use proptest::prelude::*;

    use super::*;
    use crate::build_scenes;

    proptest! {
        /// Any text: an error that names the line, or rows that build scenes, never a panic.
        #[test]
        fn arbitrary_text_never_panics(text in "\\PC{0,400}") {
            match parse_str(&text, Path::new("f.txt")) {
                Ok(rows) => {
                    let _ = build_scenes(&rows, Path::new("f.txt"));
                }
                Err(e) => prop_assert!(e.to_string().starts_with("f.txt")),
            }
        }

        /// Plausible files with random damage: errors carry a line number inside the file.
        #[test]
        fn damaged_files_report_a_real_line(
            rows in proptest::collection::vec((0u32..60, 0u32..6, -50.0f64..50.0, -50.0f64..50.0), 1..200),
            damage in 0usize..200,
            kind in 0usize..4,
        ) {
            let mut lines: Vec<String> = rows.iter().map(|(f, p, x, y)| format!("{}\t{p}.0\t{x:.2}\t{y:.2}", f * 10)).collect();
            let at = damage % lines.len();
            lines[at] = match kind {
                0 => "10\t1.0\t2.0".into(),
                1 => "10\t1.0\tx\t2.0".into(),
                2 => "10\t1.0\tinf\t2.0".into(),
                _ => lines[at].clone(),
            };
            let text = lines.join("\n");
            match parse_str(&text, Path::new("f.txt")) {
                Err(DataError::ColumnCount { line, .. } | DataError::NotNumeric { line, .. } | DataError::NotFinite { line, .. }) => {
                    prop_assert_eq!(line, at + 1)
                }
                Err(other) => prop_assert!(false, "unexpected {other}"),
                Ok(parsed) => {
                    prop_assert_eq!(kind, 3);
                    // Duplicates are possible in random rows: a clear error, not a panic.
                    if let Err(e) = build_scenes(&parsed, Path::new("f.txt")) {
                        let duplicate = matches!(e, DataError::DuplicateRow { .. });
                        prop_assert!(duplicate, "unexpected error {}", e);
                    }
                }
            }
        }
    }
}
