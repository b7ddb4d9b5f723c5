//! Checks that the documentation says what the code does, each a test that fails when they part:
//!
//! - `docs/cli.md` is the CLI reference rendered from the clap definitions (`cli.rs`), byte for byte;
//!   `TRAJEVO_UPDATE_DOCS=1` rewrites it instead of failing.
//! - `docs/config.md` lists every config key exactly once, and no key the config does not have. The
//!   keys are read from the config type itself (what its deserializer says it expects, section by
//!   section), so a key added to the config fails this test until it is documented. Every default the
//!   page gives as a TOML value is the default: setting the key to it changes nothing.
//! - The crates named in `crates/README.md` and `docs/architecture.md` are the workspace's, and the
//!   graph in `docs/architecture.md` is `scripts/crate-graph`'s output with `cargo metadata`'s edges.
//! - Every relative link (and its `#anchor`) in the repository's markdown resolves, and every
//!   repository path quoted in backticks exists.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use trajevo_config::ConfigFile;

use crate::cli::Cli;

const UPDATE_VAR: &str = "TRAJEVO_UPDATE_DOCS";
const UPDATE_COMMAND: &str = "TRAJEVO_UPDATE_DOCS=1 cargo test -p trajevo-cli --lib docs_check";

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().expect("the workspace root")
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

// ---------------------------------------------------------------------------------------------------
// docs/cli.md

/// The CLI reference as docs/cli.md holds it.
fn cli_reference() -> String {
    let options = clap_markdown::MarkdownOptions::new()
        .title("The `trajevo-rs` command line".into())
        .show_footer(false)
        .show_table_of_contents(true);
    let body = clap_markdown::help_markdown_custom::<Cli>(&options);
    format!(
        "<!-- Generated from crates/trajevo-cli/src/cli.rs by a test; do not edit. To regenerate:\n     \
         {UPDATE_COMMAND} -->\n\n{}\n",
        body.trim_end()
    )
}

#[test]
fn cli_reference_is_current() {
    let path = root().join("docs/cli.md");
    let want = cli_reference();
    if std::env::var_os(UPDATE_VAR).is_some_and(|v| v == "1") {
        std::fs::write(&path, &want).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
        return;
    }
    let have = std::fs::read_to_string(&path).unwrap_or_default();
    if have != want {
        let line = have
            .lines()
            .zip(want.lines())
            .position(|(a, b)| a != b)
            .map_or_else(|| have.lines().count().min(want.lines().count()) + 1, |i| i + 1);
        panic!(
            "docs/cli.md is not the CLI reference of the current command line (first difference at line \
             {line}: {:?} where the reference has {:?}).\nRegenerate it with:\n    {UPDATE_COMMAND}",
            have.lines().nth(line - 1).unwrap_or("<end of file>"),
            want.lines().nth(line - 1).unwrap_or("<end of file>"),
        );
    }
}

// ---------------------------------------------------------------------------------------------------
// docs/config.md

const PROBE: &str = "__probe__";

/// The fields of the config table at `path` ("" for the top level), as the config's deserializer
/// names them when it meets a key it does not know; `None` when `path` is not a table of fields (a
/// value, a list, a map of free keys).
fn fields_of(path: &str) -> Option<Vec<String>> {
    let text = if path.is_empty() { format!("{PROBE} = 0\n") } else { format!("[{path}]\n{PROBE} = 0\n") };
    let message = match toml::from_str::<ConfigFile>(&text) {
        Ok(_) => panic!("the config accepted an unknown key: {text}"),
        Err(e) => e.to_string(),
    };
    let marker = format!("unknown field `{PROBE}`, expected ");
    let rest = &message[message.find(&marker)? + marker.len()..];
    let rest = rest.lines().next().unwrap_or_default();
    Some(rest.split('`').skip(1).step_by(2).map(str::to_string).collect())
}

/// Every key of the config, dotted (`evaluator.ray.address`), found by walking its tables.
fn config_keys() -> BTreeSet<String> {
    fn walk(path: &str, keys: &mut BTreeSet<String>) {
        let fields = fields_of(path).unwrap_or_else(|| panic!("[{path}] is not a table of the config"));
        assert!(!fields.is_empty(), "no fields found for [{path}]");
        for field in fields {
            let key = if path.is_empty() { field } else { format!("{path}.{field}") };
            if fields_of(&key).is_some() {
                walk(&key, keys);
            } else {
                keys.insert(key);
            }
        }
    }
    let mut keys = BTreeSet::new();
    walk("", &mut keys);
    keys
}

/// The cells of a markdown table row, `\|` kept inside a cell.
fn cells(line: &str) -> Vec<String> {
    let inner = line.trim().trim_start_matches('|').trim_end_matches('|');
    let mut out = vec![String::new()];
    let mut chars = inner.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '\\' if chars.peek() == Some(&'|') => {
                out.last_mut().unwrap().push('|');
                chars.next();
            }
            '|' => out.push(String::new()),
            c => out.last_mut().unwrap().push(c),
        }
    }
    out.into_iter().map(|c| c.trim().to_string()).collect()
}

/// The text of a cell that is one code span and nothing else.
fn code_span(cell: &str) -> Option<&str> {
    let inner = cell.strip_prefix('`')?.strip_suffix('`')?;
    (!inner.contains('`')).then_some(inner)
}

/// The rows of docs/config.md's key tables: (line number, key, default cell).
fn documented_keys() -> Vec<(usize, String, String)> {
    let text = read(&root().join("docs/config.md"));
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if !line.trim_start().starts_with('|') {
            continue;
        }
        let cells = cells(line);
        let Some(key) = cells.first().and_then(|c| code_span(c)) else { continue };
        let dotted = key.split('.').count() >= 2
            && key
                .split('.')
                .all(|p| !p.is_empty() && p.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'));
        if dotted {
            rows.push((i + 1, key.to_string(), cells.get(1).cloned().unwrap_or_default()));
        }
    }
    rows
}

#[test]
fn config_reference_documents_every_key_once() {
    let keys = config_keys();
    // The walk itself must see the sections the page is organised by.
    for key in ["run.budget", "evaluator.ray.address", "llm.mock.rate_429", "llm.command.argv", "llm.reflector.model"] {
        assert!(keys.contains(key), "the config walk did not find {key}: {keys:?}");
    }
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut problems = Vec::new();
    for (line, key, _) in documented_keys() {
        if let Some(first) = seen.insert(key.clone(), line) {
            problems.push(format!("docs/config.md:{line}: `{key}` is documented again (first at line {first})"));
        }
    }
    for key in keys.difference(&seen.keys().cloned().collect()) {
        problems.push(format!("docs/config.md: `{key}` is a config key but has no row"));
    }
    for (key, line) in &seen {
        if !keys.contains(key) {
            problems.push(format!("docs/config.md:{line}: `{key}` is not a key of the config"));
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

/// A config as the serializer writes it, to compare two parses whatever their types.
fn parsed(text: &str) -> Result<toml::Value, String> {
    let file = toml::from_str::<ConfigFile>(text).map_err(|e| e.to_string())?;
    toml::Value::try_from(&file).map_err(|e| e.to_string())
}

#[test]
fn config_reference_defaults_are_the_defaults() {
    let mut checked = 0;
    let mut problems = Vec::new();
    for (line, key, default) in documented_keys() {
        let Some(value) = code_span(&default) else { continue };
        let (section, leaf) = key.rsplit_once('.').unwrap();
        // The section with only what it requires (`[llm.command]` needs its argv).
        let base = match section {
            "llm.command" if leaf != "argv" => "[llm.command]\nargv = [\"program\"]\n".to_string(),
            _ => format!("[{section}]\n"),
        };
        let with = format!("{base}{leaf} = {value}\n");
        match (parsed(&base), parsed(&with)) {
            (Ok(a), Ok(b)) if a == b => checked += 1,
            (Ok(_), Ok(_)) => problems.push(format!(
                "docs/config.md:{line}: `{key}` = {value} is not its default (setting it changes the config)"
            )),
            (_, Err(e)) => problems.push(format!("docs/config.md:{line}: `{key}` = {value} does not parse: {e}")),
            (Err(e), _) => problems.push(format!("[{section}] alone does not parse: {e}")),
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    assert!(checked >= 40, "only {checked} documented defaults were checked: is the page's table format still read?");
}

/// The ```toml blocks of a markdown file: (line of the fence, text).
fn toml_blocks(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut open: Option<(usize, String)> = None;
    for (i, line) in text.lines().enumerate() {
        let fence = line.trim_start().starts_with("```");
        match &mut open {
            Some(_) if fence => out.push(open.take().unwrap()),
            Some((_, body)) => {
                body.push_str(line);
                body.push('\n');
            }
            None if fence && line.trim() == "```toml" => open = Some((i + 1, String::new())),
            None => {}
        }
    }
    out
}

#[test]
fn config_examples_in_the_docs_parse() {
    let root = root();
    let mut problems = Vec::new();
    let mut checked = Vec::new();
    for file in markdown_files(&root) {
        let shown = file.strip_prefix(&root).unwrap().display().to_string();
        for (line, block) in toml_blocks(&read(&file)) {
            checked.push(shown.clone());
            if let Err(e) = toml::from_str::<ConfigFile>(&block) {
                problems.push(format!("{shown}:{line}: this config example does not parse: {e}"));
            } else if shown == "README.md" {
                // The README's is a whole config a reader may copy: it must also be valid.
                if let Err(e) = trajevo_config::Config::parse(&block, Path::new("/example/zara1.toml")) {
                    problems.push(format!("{shown}:{line}: this config is not valid: {e}"));
                }
            }
        }
    }
    assert!(checked.iter().any(|f| f == "README.md"), "no ```toml block found in README.md (found in {checked:?})");
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

// ---------------------------------------------------------------------------------------------------
// The crate lists

/// The workspace members and their normal workspace dependencies, from `cargo metadata`.
fn workspace() -> BTreeMap<String, (PathBuf, BTreeSet<String>)> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline"])
        .current_dir(root())
        .output()
        .expect("cargo metadata runs");
    assert!(out.status.success(), "cargo metadata failed: {}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("cargo metadata's JSON");
    let members: BTreeSet<&str> =
        meta["workspace_members"].as_array().unwrap().iter().map(|m| m.as_str().unwrap()).collect();
    let packages: Vec<&serde_json::Value> =
        meta["packages"].as_array().unwrap().iter().filter(|p| members.contains(p["id"].as_str().unwrap())).collect();
    let names: BTreeSet<&str> = packages.iter().map(|p| p["name"].as_str().unwrap()).collect();
    packages
        .iter()
        .map(|p| {
            let deps = p["dependencies"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| d["kind"].is_null() && names.contains(d["name"].as_str().unwrap()))
                .map(|d| d["name"].as_str().unwrap().to_string())
                .collect();
            (p["name"].as_str().unwrap().to_string(), (PathBuf::from(p["manifest_path"].as_str().unwrap()), deps))
        })
        .collect()
}

/// Markdown without its HTML comments (where placeholders for the maintainers live).
fn without_comments(text: &str) -> String {
    let mut out = String::new();
    let mut rest = text;
    while let Some(start) = rest.find("<!--") {
        out.push_str(&rest[..start]);
        rest = rest[start..].find("-->").map_or("", |end| &rest[start + end + 3..]);
    }
    out.push_str(rest);
    out
}

#[test]
fn crate_lists_are_the_workspace_members() {
    let root = root();
    let workspace = workspace();
    let under_crates: BTreeSet<String> = workspace
        .iter()
        .filter(|(_, (manifest, _))| manifest.starts_with(root.join("crates")))
        .map(|(name, _)| name.clone())
        .collect();
    assert!(under_crates.len() >= 10, "cargo metadata found only {under_crates:?}");

    // crates/README.md: one table row per crate.
    let table: BTreeSet<String> = without_comments(&read(&root.join("crates/README.md")))
        .lines()
        .filter(|l| l.trim_start().starts_with('|'))
        .filter_map(|l| code_span(&cells(l)[0]).map(str::to_string))
        .filter(|c| c.starts_with("trajevo-"))
        .collect();
    assert_eq!(table, under_crates, "crates/README.md's table must list exactly the crates under crates/");

    // docs/architecture.md: one bullet per crate under "The crates".
    let arch = without_comments(&read(&root.join("docs/architecture.md")));
    let bullets: BTreeSet<String> = arch
        .lines()
        .filter_map(|l| l.strip_prefix("- `trajevo-"))
        .filter_map(|l| l.split('`').next())
        .map(|n| format!("trajevo-{n}"))
        .collect();
    assert_eq!(
        bullets, under_crates,
        "docs/architecture.md must have one \"- `crate`\" bullet per crate under crates/"
    );
}

#[test]
fn architecture_graph_is_cargo_metadata() {
    let root = root();
    let doc = read(&root.join("docs/architecture.md"));
    let block = doc
        .split_once("<!-- crate-graph:start -->")
        .and_then(|(_, rest)| rest.split_once("<!-- crate-graph:end -->"))
        .map(|(block, _)| block)
        .expect("docs/architecture.md has a <!-- crate-graph:start --> ... <!-- crate-graph:end --> block");
    let body = block.trim().trim_start_matches("```text").trim_end_matches("```").trim();

    // The block's edges (shown and implied) are the workspace's.
    let mut drawn: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for line in body.lines() {
        let mut words = line.split_whitespace();
        let (_layer, name) = (words.next(), words.next().expect("a crate name"));
        let deps = line.split_once("->").map_or("", |(_, d)| d);
        let deps = deps.replace(['(', ')', '+', ','], " ");
        drawn.insert(name.to_string(), deps.split_whitespace().filter(|d| *d != "none").map(str::to_string).collect());
    }
    let actual: BTreeMap<String, BTreeSet<String>> =
        workspace().into_iter().map(|(name, (_, deps))| (name, deps)).collect();
    assert_eq!(
        drawn, actual,
        "docs/architecture.md's crate graph is not the workspace's: rerun scripts/crate-graph and paste its output \
         between the crate-graph markers"
    );

    // And it is what the script prints (its layers and order too).
    let out = std::process::Command::new(root.join("scripts/crate-graph"))
        .current_dir(&root)
        .output()
        .expect("scripts/crate-graph runs (python3)");
    assert!(out.status.success(), "scripts/crate-graph failed: {}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(
        body,
        String::from_utf8(out.stdout).unwrap().trim(),
        "docs/architecture.md's crate graph is not scripts/crate-graph's output: paste it between the markers"
    );
}

// ---------------------------------------------------------------------------------------------------
// Links

/// The repository's markdown files (not build output, the venv or run folders).
fn markdown_files(root: &Path) -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        let mut entries: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
        entries.sort();
        for path in entries {
            let name = path.file_name().unwrap().to_string_lossy().to_string();
            if name.starts_with('.') || ["target", "runs", "node_modules", "__pycache__"].contains(&name.as_str()) {
                continue;
            }
            if path.is_dir() {
                walk(&path, out);
            } else if name.ends_with(".md") {
                out.push(path);
            }
        }
    }
    let mut out = Vec::new();
    walk(root, &mut out);
    out
}

/// GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter(|c| c.is_alphanumeric() || *c == ' ' || *c == '-' || *c == '_')
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

/// The text outside fenced code blocks, line by line (fenced lines as empty ones, so line numbers hold).
fn prose_lines(text: &str) -> Vec<String> {
    let mut fenced = false;
    text.lines()
        .map(|line| {
            if line.trim_start().starts_with("```") {
                fenced = !fenced;
                return String::new();
            }
            if fenced { String::new() } else { line.to_string() }
        })
        .collect()
}

/// The anchors a markdown file offers: its headings' (with GitHub's -1, -2 for repeats) and `id="…"`.
fn anchors(text: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for line in prose_lines(text) {
        if let Some(heading) = line.strip_prefix('#') {
            let heading = heading.trim_start_matches('#');
            let base = slug(heading);
            let n = counts.entry(base.clone()).or_default();
            out.insert(if *n == 0 { base.clone() } else { format!("{base}-{n}") });
            *n += 1;
        }
        let mut rest = line.as_str();
        while let Some(i) = rest.find("id=\"") {
            rest = &rest[i + 4..];
            if let Some(end) = rest.find('"') {
                out.insert(rest[..end].to_string());
            }
        }
    }
    out
}

/// `[text](target)` links of a line.
fn links(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(i) = rest.find("](") {
        rest = &rest[i + 2..];
        if let Some(end) = rest.find(')') {
            out.push(rest[..end].trim().to_string());
        }
    }
    out
}

/// Repository paths quoted as code: `docs/x.md`, `crates/.../y.rs`, `tests/z/`.
fn quoted_paths(line: &str) -> Vec<String> {
    const ROOTS: [&str; 9] =
        ["docs/", "crates/", "tests/", "benches/", "scripts/", "configs/", "python/", "data/", ".ci/"];
    line.split('`')
        .skip(1)
        .step_by(2)
        .filter(|s| ROOTS.iter().any(|r| s.starts_with(r)))
        .filter(|s| !s.contains(|c: char| c.is_whitespace() || "<>*{}$|…".contains(c)) && !s.contains("..."))
        .map(|s| s.trim_end_matches([',', '.', ':', ';']).to_string())
        .collect()
}

#[test]
fn every_link_and_quoted_path_resolves() {
    let root = root();
    let files = markdown_files(&root);
    assert!(files.iter().any(|f| f.ends_with("docs/config.md")), "no markdown found under {}", root.display());
    let mut anchor_cache: BTreeMap<PathBuf, BTreeSet<String>> = BTreeMap::new();
    let mut problems = Vec::new();
    for file in &files {
        let text = read(file);
        let shown = file.strip_prefix(&root).unwrap().display().to_string();
        for (i, line) in prose_lines(&text).iter().enumerate() {
            let at = format!("{shown}:{}", i + 1);
            for link in links(line) {
                if link.contains("://") || link.starts_with("mailto:") {
                    continue;
                }
                let (path, anchor) = link.split_once('#').map_or((link.as_str(), None), |(p, a)| (p, Some(a)));
                let target = if path.is_empty() { file.clone() } else { file.parent().unwrap().join(path) };
                if !target.exists() {
                    problems.push(format!("{at}: link to {link}: {} does not exist", target.display()));
                    continue;
                }
                if let Some(anchor) = anchor {
                    if target.is_dir() || target.extension().is_none_or(|e| e != "md") {
                        problems.push(format!("{at}: link to {link}: an anchor into a file that is not markdown"));
                        continue;
                    }
                    let target = target.canonicalize().unwrap();
                    let offered = anchor_cache.entry(target.clone()).or_insert_with(|| anchors(&read(&target)));
                    if !offered.contains(anchor) {
                        problems.push(format!("{at}: link to {link}: no heading gives #{anchor}"));
                    }
                }
            }
            for path in quoted_paths(line) {
                if !root.join(&path).exists() {
                    problems.push(format!("{at}: `{path}` does not exist in the repository"));
                }
            }
        }
    }
    assert!(problems.is_empty(), "{} broken references:\n{}", problems.len(), problems.join("\n"));
}

#[test]
fn the_checkers_see_what_they_check() {
    // Each helper on a case it must catch, so that a checker that finds nothing cannot pass silently.
    assert_eq!(slug(" `trajevo-rs run CONFIG`: evolve a heuristic"), "trajevo-rs-run-config-evolve-a-heuristic");
    assert_eq!(links("see [a](docs/x.md#y) and [b](z.md)"), ["docs/x.md#y", "z.md"]);
    assert_eq!(
        quoted_paths("in `docs/x.md`, `runs/<name>` and `crates/a/src/b.rs`."),
        ["docs/x.md", "crates/a/src/b.rs"]
    );
    assert_eq!(cells("| `a.b` | `\"x\\|y\"` | z |"), ["`a.b`", "`\"x|y\"`", "z"]);
    let a = anchors("# T\n## Same\n## Same\n```\n# not a heading\n```\n<a id=\"here\"></a>\n");
    assert_eq!(a, ["here", "same", "same-1", "t"].into_iter().map(String::from).collect());
    assert_eq!(without_comments("a<!-- b -->c<!-- d\ne -->f"), "acf");
    assert_eq!(fields_of("evaluator.ray").unwrap().first().map(String::as_str), Some("address"));
    assert_eq!(fields_of("run.budget"), None);
}
