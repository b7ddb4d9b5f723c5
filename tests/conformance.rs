//! The mock LLM is the reference other tools test against: the official `openai` Python client
//! (installed into `.venv` by `scripts/bootstrap` from `python/requirements-dev.txt`) checks its every
//! response with strict validation: the normal answer, streaming, `/v1/models`, the errors by status
//! and every fault it injects (`tests/conformance/openai_sdk.py`). A missing package fails the test.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;

use trajevo_llm::{MockOptions, MockServer};

fn venv_python() -> PathBuf {
    let python = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    assert!(python.is_file(), "{} is missing: run scripts/bootstrap", python.display());
    python
}

#[test]
fn the_official_openai_client_validates_every_mock_response() {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    let quick = MockOptions { latency_ms: 0, ..MockOptions::default() };
    // One mock per fault, injecting it on every request.
    let faults: Vec<(&str, MockOptions)> = vec![
        ("normal", quick.clone()),
        ("rate_429", MockOptions { rate_429: 1.0, ..quick.clone() }),
        ("rate_500", MockOptions { rate_500: 1.0, ..quick.clone() }),
        ("slow", MockOptions { rate_slow: 1.0, slow_ms: 3000, ..quick.clone() }),
        ("reset", MockOptions { rate_reset: 1.0, ..quick.clone() }),
        ("malformed", MockOptions { rate_malformed: 1.0, ..quick.clone() }),
        ("empty_choices", MockOptions { rate_empty_choices: 1.0, ..quick.clone() }),
        ("oversize", MockOptions { rate_oversize: 1.0, ..quick.clone() }),
        ("no_code", MockOptions { rate_no_code: 1.0, ..quick.clone() }),
    ];
    let (servers, urls): (Vec<MockServer>, BTreeMap<&str, String>) = runtime.block_on(async {
        let mut servers = Vec::new();
        let mut urls = BTreeMap::new();
        for (name, config) in faults {
            let server = MockServer::start(config, 0).await.unwrap();
            urls.insert(name, server.base_url());
            servers.push(server);
        }
        (servers, urls)
    });
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/conformance/openai_sdk.py");
    let output = Command::new(venv_python())
        .arg(&script)
        .arg(serde_json::to_string(&urls).unwrap())
        // Nothing of the developer's environment (a proxy, an OPENAI_BASE_URL) may redirect the client.
        .env_remove("OPENAI_BASE_URL")
        .env_remove("OPENAI_API_KEY")
        .env("NO_PROXY", "127.0.0.1,localhost")
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
    drop(servers);
    assert!(output.status.success(), "the openai client rejected the mock:\n{text}");
    assert!(text.contains("all checks passed"), "{text}");
    // Every check ran (none silently skipped).
    assert_eq!(text.lines().filter(|l| l.starts_with("ok ")).count(), 12, "{text}");
}
