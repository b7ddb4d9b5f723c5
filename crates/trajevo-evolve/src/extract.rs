//! Getting the heuristic out of an LLM answer.

pub const ENTRY: &str = "predict_trajectory";

/// The Python code of an answer: the first fenced block (```python, ```py or bare ```) that defines
/// a function, else unfenced code starting at the first top-level `import`/`def`. When no function is
/// called `predict_trajectory`, the last top-level function (helpers usually come first) is aliased
/// to that name. `Err` says why nothing usable was found.
pub fn extract_code(answer: &str) -> Result<String, String> {
    // A byte-order mark is an encoding artefact, not code: it would hide the line it starts.
    let answer = answer.replace("\r\n", "\n").replace('\u{feff}', "");
    let blocks = fenced_blocks(&answer);
    let code = match blocks.iter().find(|b| defines_function(b)) {
        Some(block) => block.clone(),
        None => {
            let start = answer
                .lines()
                .position(|l| l.starts_with("def ") || l.starts_with("import ") || l.starts_with("from "))
                .ok_or_else(|| "the answer contains no Python function".to_string())?;
            let code: String = answer.lines().skip(start).collect::<Vec<_>>().join("\n");
            if !defines_function(&code) {
                return Err("the answer contains no Python function".into());
            }
            code
        }
    };
    Ok(tidy(&code))
}

/// Source made without an LLM (the offline control), tidied as the code of an answer is: the same
/// source as a replay reads from its journaled answer (the source as one python block).
pub(crate) fn tidy_code(source: &str) -> Result<String, String> {
    let source = source.replace("\r\n", "\n").replace('\u{feff}', "");
    if !defines_function(&source) {
        return Err("the source contains no Python function".into());
    }
    Ok(tidy(&source))
}

/// Trailing spaces and blank edge lines dropped, one final newline, and the entry point aliased to the
/// last top-level function when no function has its name. `code` defines a function.
fn tidy(code: &str) -> String {
    let mut code: String =
        code.lines().map(str::trim_end).collect::<Vec<_>>().join("\n").trim_matches('\n').to_string();
    code.push('\n');
    let functions = top_level_functions(&code);
    if !functions.iter().any(|f| f == ENTRY) {
        let last = functions.last().expect("defines_function checked");
        code.push_str(&format!("\n\n{ENTRY} = {last}\n"));
    }
    code
}

/// Contents of ```python (or ```py, or bare ```) fences; other languages are skipped. An unclosed last
/// fence (a truncated answer) runs to the end.
fn fenced_blocks(text: &str) -> Vec<String> {
    enum State<'a> {
        Outside,
        Python(Vec<&'a str>),
        Other,
    }
    let mut blocks = Vec::new();
    let mut state = State::Outside;
    for line in text.lines() {
        let fence = line.trim_start().strip_prefix("```");
        state = match (state, fence) {
            (State::Outside, Some(lang)) => {
                let lang = lang.trim().to_ascii_lowercase();
                if matches!(lang.as_str(), "" | "python" | "py" | "python3") {
                    State::Python(Vec::new())
                } else {
                    State::Other
                }
            }
            (State::Python(lines), Some(_)) => {
                blocks.push(lines.join("\n"));
                State::Outside
            }
            (State::Other, Some(_)) => State::Outside,
            (State::Python(mut lines), None) => {
                lines.push(line);
                State::Python(lines)
            }
            (other, None) => other,
        };
    }
    if let State::Python(lines) = state {
        blocks.push(lines.join("\n"));
    }
    blocks
}

fn defines_function(code: &str) -> bool {
    !top_level_functions(code).is_empty()
}

/// Names of `def name(` at column 0.
fn top_level_functions(code: &str) -> Vec<String> {
    code.lines()
        .filter_map(|l| l.strip_prefix("def "))
        .filter_map(|rest| rest.split_once('(').map(|(name, _)| name.trim().to_string()))
        .filter(|name| !name.is_empty() && name.chars().all(|c| c.is_alphanumeric() || c == '_'))
        .collect()
}

pub use trajevo_eval::code_hash;

/// Journals written before the exact-source sha256 (evaluator protocol 1, the recorded runs among
/// them) hold a 16-digit hash of the source without trailing spaces, blank and comment-only lines.
pub const LEGACY_HASH_LEN: usize = 16;

/// That legacy hash of `code`.
pub fn legacy_code_hash(code: &str) -> String {
    use sha2::Digest;
    let normal: Vec<&str> =
        code.lines().map(str::trim_end).filter(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#')).collect();
    sha2::Sha256::digest(normal.join("\n").as_bytes())[..8].iter().map(|b| format!("{b:02x}")).collect()
}

/// Whether a journaled code hash (today's sha256, or a legacy one) is that of `code`.
pub fn is_hash_of(recorded: &str, code: &str) -> bool {
    if recorded.len() == LEGACY_HASH_LEN { legacy_code_hash(code) == recorded } else { code_hash(code) == recorded }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn takes_the_python_block() {
        let answer = "Sure! Here it is:\n\n```python\nimport numpy as np\n\ndef predict_trajectory(t):\n    return t\n```\nHope it helps.";
        assert_eq!(extract_code(answer).unwrap(), "import numpy as np\n\ndef predict_trajectory(t):\n    return t\n");
    }

    /// Issue 16, 9: a byte-order mark before the code (an answer as some tools save it) is not text
    /// that hides the first line.
    #[test]
    fn a_byte_order_mark_before_unfenced_code_is_dropped() {
        for answer in [
            "\u{feff}import numpy as np\n\ndef predict_trajectory(t):\n    return np.zeros(1)\n",
            "```python\n\u{feff}import numpy as np\n\ndef predict_trajectory(t):\n    return np.zeros(1)\n```",
        ] {
            let code = extract_code(answer).unwrap();
            assert!(code.starts_with("import numpy as np\n"), "{code:?}");
        }
    }

    #[test]
    fn skips_blocks_without_functions_and_other_languages() {
        let answer = "```bash\npip install numpy\n```\n```python\nx = 1\n```\n```py\ndef predict_trajectory(t):\n    return t\n```";
        assert_eq!(extract_code(answer).unwrap(), "def predict_trajectory(t):\n    return t\n");
    }

    #[test]
    fn renamed_function_gets_an_alias() {
        let answer = "```python\ndef _helper(v):\n    return v\n\ndef forecast(trajectory):\n    return _helper(trajectory)\n```";
        let code = extract_code(answer).unwrap();
        assert!(code.ends_with("\npredict_trajectory = forecast\n"), "{code}");
    }

    #[test]
    fn unfenced_and_truncated_answers() {
        let bare = "Here:\nimport numpy as np\ndef predict_trajectory(t):\n    return t";
        assert!(extract_code(bare).unwrap().starts_with("import numpy as np\ndef predict_trajectory"));
        let truncated = "```python\ndef predict_trajectory(t):\n    return t";
        assert_eq!(extract_code(truncated).unwrap(), "def predict_trajectory(t):\n    return t\n");
        let crlf = "```python\r\ndef predict_trajectory(t):  \r\n    return t\r\n```";
        assert_eq!(extract_code(crlf).unwrap(), "def predict_trajectory(t):\n    return t\n");
    }

    #[test]
    fn answers_without_code_are_errors() {
        for answer in ["I think you should use a Kalman filter.", "```python\nprint('hi')\n```", ""] {
            assert!(extract_code(answer).is_err(), "{answer:?}");
        }
    }

    #[test]
    fn hash_is_of_the_exact_source() {
        // The search dedupes on this hash: programs that differ only inside a string are two programs.
        let a = "CONFIG = '''\n# 1.0\n'''\ndef predict_trajectory(t):\n    return t\n";
        let b = "CONFIG = '''\n# 9.0\n'''\ndef predict_trajectory(t):\n    return t\n";
        assert_ne!(code_hash(a), code_hash(b));
        assert_eq!(code_hash(a).len(), 64);
    }
}

#[cfg(test)]
mod properties {
    use proptest::prelude::*;

    use super::*;

    proptest! {
        /// Any answer: code that defines predict_trajectory, or a reason, never a panic.
        #[test]
        fn arbitrary_answers_never_panic(answer in "\\PC{0,500}") {
            if let Ok(code) = extract_code(&answer) {
                prop_assert!(code.contains("def ") && code.contains(ENTRY));
            }
        }

        /// Code wrapped in chatter and fences of any kind is found again.
        #[test]
        fn wrapped_code_is_found(
            before in "[a-zA-Z .,!\n]{0,80}",
            after in "[a-zA-Z .,!\n]{0,80}",
            name in "[a-z][a-z_]{0,12}",
            fence in prop::sample::select(vec!["```python", "```py", "```", "```Python"]),
        ) {
            let body = format!("import numpy as np\n\ndef {name}(trajectory):\n    return trajectory\n");
            let answer = format!("{before}\n{fence}\n{body}```\n{after}");
            let code = extract_code(&answer).unwrap();
            prop_assert!(code.starts_with("import numpy as np\n"));
            let def = format!("def {name}(trajectory)");
            let alias = format!("{ENTRY} = {name}\n");
            prop_assert!(code.contains(&def));
            prop_assert!(name == ENTRY || code.ends_with(&alias));
        }
    }
}
