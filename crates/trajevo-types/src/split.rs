use std::fmt;
use std::str::FromStr;

/// A split or part name that is none of the known ones.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum UnknownName {
    Split(String),
    Part(String),
}

impl fmt::Display for UnknownName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            UnknownName::Split(s) => {
                write!(f, "unknown split {s:?}; expected one of eth, hotel, univ, zara1, zara2, sdd")
            }
            UnknownName::Part(s) => write!(f, "unknown part {s:?}; expected one of train, val, test"),
        }
    }
}

impl std::error::Error for UnknownName {}

/// A benchmark split: the five ETH-UCY leave-one-out scenes and the SDD cross-dataset test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Eth,
    Hotel,
    Univ,
    Zara1,
    Zara2,
    Sdd,
    /// A dataset of one's own (`[data] dataset = "custom"`): its parts are the config's file lists.
    /// Not in [`Split::ALL`] (the benchmark's splits), not parsed from a split name.
    Custom,
}

impl Split {
    pub const ALL: [Split; 6] = [Split::Eth, Split::Hotel, Split::Univ, Split::Zara1, Split::Zara2, Split::Sdd];
    pub const ETH_UCY: [Split; 5] = [Split::Eth, Split::Hotel, Split::Univ, Split::Zara1, Split::Zara2];

    pub fn name(self) -> &'static str {
        match self {
            Split::Eth => "eth",
            Split::Hotel => "hotel",
            Split::Univ => "univ",
            Split::Zara1 => "zara1",
            Split::Zara2 => "zara2",
            Split::Sdd => "sdd",
            Split::Custom => "custom",
        }
    }

    /// Parts this split has: SDD is test-only.
    pub fn parts(self) -> &'static [Part] {
        match self {
            Split::Sdd => &[Part::Test],
            _ => &[Part::Train, Part::Val, Part::Test],
        }
    }

    /// SDD coordinates are pixels / 100; errors × 100 are pixels.
    pub fn pixel_scale(self) -> Option<f64> {
        (self == Split::Sdd).then_some(100.0)
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Split {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, UnknownName> {
        Split::ALL
            .into_iter()
            .find(|split| split.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| UnknownName::Split(s.to_string()))
    }
}

/// Which files of a split: `train`/`val` are the other scenes, `test` the held-out one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Part {
    Train,
    Val,
    Test,
}

impl Part {
    pub const ALL: [Part; 3] = [Part::Train, Part::Val, Part::Test];

    pub fn name(self) -> &'static str {
        match self {
            Part::Train => "train",
            Part::Val => "val",
            Part::Test => "test",
        }
    }
}

impl fmt::Display for Part {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Part {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, UnknownName> {
        Part::ALL
            .into_iter()
            .find(|part| part.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| UnknownName::Part(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for split in Split::ALL {
            assert_eq!(split.name().parse::<Split>().unwrap(), split);
        }
        for part in Part::ALL {
            assert_eq!(part.name().parse::<Part>().unwrap(), part);
        }
        assert!(matches!("ZARA1".parse::<Split>(), Ok(Split::Zara1)));
    }

    #[test]
    fn unknown_names_are_errors() {
        let err = "zara3".parse::<Split>().unwrap_err();
        assert!(err.to_string().contains("zara3"), "{err}");
        assert!(matches!("dev".parse::<Part>(), Err(UnknownName::Part(_))));
    }
}
