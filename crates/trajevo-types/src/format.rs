use std::fmt;
use std::str::FromStr;

/// The file format of a dataset of one's own (`data.format`, `data check --format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DataFormat {
    /// Social-GAN text: `frame ped_id x y` per line, whitespace-separated (the benchmark's format).
    #[default]
    SocialGan,
    /// TrajNet++ ndjson: `{"scene": {...}}` and `{"track": {...}}` lines; scenes are taken as given.
    Trajnet,
    /// CSV with a header naming `frame,agent,x,y` (in any order; other columns are ignored).
    Csv,
}

impl DataFormat {
    pub const ALL: [DataFormat; 3] = [DataFormat::SocialGan, DataFormat::Trajnet, DataFormat::Csv];

    pub fn name(self) -> &'static str {
        match self {
            DataFormat::SocialGan => "social-gan",
            DataFormat::Trajnet => "trajnet",
            DataFormat::Csv => "csv",
        }
    }

    /// File name endings a folder of this format is searched for.
    pub fn extensions(self) -> &'static [&'static str] {
        match self {
            DataFormat::SocialGan => &["txt"],
            DataFormat::Trajnet => &["ndjson", "json"],
            DataFormat::Csv => &["csv"],
        }
    }
}

impl fmt::Display for DataFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A format name that is none of [`DataFormat::ALL`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownFormat(pub String);

impl fmt::Display for UnknownFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "unknown data format {:?}; expected one of social-gan, trajnet, csv", self.0)
    }
}

impl std::error::Error for UnknownFormat {}

impl FromStr for DataFormat {
    type Err = UnknownFormat;
    fn from_str(s: &str) -> Result<Self, UnknownFormat> {
        DataFormat::ALL
            .into_iter()
            .find(|f| f.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| UnknownFormat(s.to_string()))
    }
}
