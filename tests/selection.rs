//! The scene groups and the final pick on real mock runs: every candidate's figures per training scene
//! group and every fitness aggregation are journaled (and agree with `analyze`, which scores each group
//! on its own), the prompts show them, the finalists are scored on the validation part before the test
//! part is opened, and the summary and the report show fitness, validation and test. A run with each
//! aggregation selects by it, completes, and resumes from a cut journal to the same end.

mod common;

use std::path::{Path, PathBuf};

use serde_json::Value;

use common::{journal, of_kind, summary};

const AGGREGATIONS: [&str; 5] = ["pooled", "macro", "relative", "worst", "upper"];

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// A small mock run holding HOTEL out (20 scenes per file, one generation), with `extra` patches.
fn mock_run(tmp: &Path, extra: &[(&str, &str)]) -> PathBuf {
    let out = tmp.join("runs");
    let mut patches = vec![
        ("budget = 30 ", "budget = 10 "),
        ("split = \"zara1\"", "split = \"hotel\""),
        ("max_scenes_per_file = 60 ", "max_scenes_per_file = 20 "),
        ("latency_ms = 50", "latency_ms = 1"),
    ];
    patches.extend_from_slice(extra);
    let cfg = common::quickstart(tmp, &patches);
    let o = common::trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    common::run_folder(&out).expect("a run folder")
}

#[test]
fn a_mock_run_journals_groups_and_picks_its_best_on_validation_before_the_test() {
    let tmp = tempfile::tempdir().unwrap();
    let run = mock_run(tmp.path(), &[]);
    let events = journal(&run);
    let s = summary(&run);

    // The reference (CVM) on the fitness part, per group; hotel, held out, is in none.
    let reference = of_kind(&events, "reference");
    let on_train: Vec<_> = reference.iter().filter(|r| r["part"] == "train").collect();
    assert_eq!(on_train.len(), 1, "{reference:?}");
    let groups: Vec<&str> =
        on_train[0]["groups"].as_array().unwrap().iter().map(|g| g["group"].as_str().unwrap()).collect();
    assert_eq!(groups, ["eth", "univ", "zara1", "zara2", "zara3"]);

    // Every scored candidate: its groups (covering every fitness scene) and all five aggregations,
    // `pooled` being its J.
    let scored: Vec<&Value> = of_kind(&events, "candidate").into_iter().filter(|c| c["summary"].is_object()).collect();
    assert!(scored.len() >= 5);
    for c in &scored {
        let g = c["groups"].as_array().unwrap_or_else(|| panic!("no groups: {c}"));
        let names: Vec<&str> = g.iter().map(|g| g["group"].as_str().unwrap()).collect();
        assert_eq!(names, groups);
        let scenes: u64 = g.iter().map(|g| g["scenes"].as_u64().unwrap()).sum();
        assert_eq!(scenes, s["fitness_scenes"].as_u64().unwrap());
        for a in AGGREGATIONS {
            assert!(c["fitness"][a].is_number(), "{} lacks {a}: {}", c["id"], c["fitness"]);
        }
        assert_eq!(c["fitness"]["pooled"], c["summary"]["objective"]);
        // J is linear in the scenes: the scene-weighted mean of the group J is J (to rounding).
        let pooled = g.iter().map(|g| f(&g["objective"]) * f(&g["scenes"])).sum::<f64>() / scenes as f64;
        assert!((pooled - f(&c["summary"]["objective"])).abs() < 1e-9, "{}", c["id"]);
    }

    // The prompts show where a parent is weak and that the test scene is unseen.
    let prompts: Vec<String> = of_kind(&events, "llm").iter().map(|l| l["prompt"].to_string()).collect();
    assert!(prompts.iter().any(|p| p.contains("J per training scene: eth ") && p.contains("(CVM ")), "no groups");
    let generation_prompts = prompts.iter().filter(|p| p.contains("Where the search stands")).count();
    let told = prompts.iter().filter(|p| p.contains("Training scenes: eth (") && p.contains("tested on hotel")).count();
    assert!(generation_prompts > 0);
    assert_eq!(told, generation_prompts, "every generation prompt names the training scenes and the held-out one");

    // The finalists are validated, then the pick is journaled, then the test part is opened.
    let position = |kind: &str| events.iter().position(|e| e["event"] == kind);
    let pick_at = position("final_pick").expect("a final pick");
    let pick = &events[pick_at];
    assert_eq!(pick["rule"], "validation");
    let finalists: Vec<&str> = pick["finalists"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    let validations = of_kind(&events, "validation");
    assert_eq!(validations.len(), finalists.len());
    assert!(finalists.len() >= 2 && finalists.len() <= 5, "{finalists:?}");
    for (i, e) in events.iter().enumerate() {
        if e["event"] == "validation" || e["event"] == "reference" && e["part"] == "val" {
            assert!(i < pick_at, "validation after the pick");
        }
        if e["event"] == "test" || e["event"] == "finalist_test" {
            assert!(i > pick_at, "the test part was opened before the pick");
        }
    }
    assert_eq!(of_kind(&events, "test").len(), 1);
    assert_eq!(of_kind(&events, "finalist_test").len(), finalists.len() - 1);
    // The pick is the finalist of lowest validation J (pooled), the first of equals.
    let val_j = |id: &str| f(&validations.iter().find(|v| v["id"] == id).unwrap()["summary"]["objective"]);
    let lowest = finalists.iter().copied().fold(None::<&str>, |b, id| match b {
        Some(b) if val_j(b) <= val_j(id) => Some(b),
        _ => Some(id),
    });
    assert_eq!(pick["id"].as_str(), lowest);
    // The finalists are the best by fitness, in order.
    let fit = |id: &str| f(&scored.iter().find(|c| c["id"] == id).unwrap()["summary"]["objective"]);
    assert!(finalists.windows(2).all(|w| fit(w[0]) <= fit(w[1])), "{finalists:?}");

    // The summary: the pick, and every finalist's fitness, validation and test.
    assert_eq!(s["best_id"], pick["id"]);
    assert_eq!(s["final_pick"], "validation");
    assert_eq!(s["fitness"], "pooled");
    let rows = s["finalists"].as_array().unwrap();
    assert_eq!(rows.len(), finalists.len());
    for r in rows {
        let id = r["id"].as_str().unwrap();
        assert_eq!(f(&r["validation_objective"]), val_j(id));
        assert_eq!(f(&r["fitness_objective"]), fit(id));
        assert!(r["test_objective"].is_number(), "{r}");
        assert_eq!(r["picked"], Value::Bool(id == s["best_id"]));
    }
    assert_eq!(s["best_groups"].as_array().unwrap().len(), groups.len());
    // Every scored candidate's J per group is in the summary too.
    for c in &scored {
        let js: Vec<f64> = c["groups"].as_array().unwrap().iter().map(|g| f(&g["objective"])).collect();
        let in_summary: Vec<f64> =
            s["candidate_groups"][c["id"].as_str().unwrap()].as_array().unwrap().iter().map(f).collect();
        assert_eq!(in_summary, js, "{}", c["id"]);
    }
    let best = std::fs::read_to_string(run.join("best.py")).unwrap();
    assert_eq!(
        best,
        std::fs::read_to_string(run.join("candidates").join(format!("{}.py", pick["id"].as_str().unwrap()))).unwrap()
    );

    // The report shows both tables.
    let o = common::trajevo(&["report", run.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let html = std::fs::read_to_string(run.join("report.html")).unwrap();
    assert!(html.contains("Final pick: fitness, validation and test") && html.contains("final best"));
    assert!(html.contains("Per training scene: J and its ratio to CVM") && html.contains("univ ("));
    // And the plot of each family's best relative to CVM per group.
    assert!(html.contains("Per training scene, relative to CVM") && html.contains("× CVM</title>"));
    assert!(html.contains("Every candidate per training scene"));
    for c in &scored {
        assert!(html.contains(&format!("<td>{}</td>", c["id"].as_str().unwrap())), "{} not in the report", c["id"]);
    }

    // `analyze` scores every group on its own: the same figures as the journal's, from one evaluation.
    let o = common::trajevo(&["analyze", run.to_str().unwrap(), "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let analysis: Value = serde_json::from_str(&common::stdout(&o)).unwrap();
    let mut checked = 0;
    for row in analysis["candidates"].as_array().unwrap() {
        let Some(c) = scored.iter().find(|c| c["id"] == row["id"]) else { continue };
        for (a, b) in row["groups"].as_array().unwrap().iter().zip(c["groups"].as_array().unwrap()) {
            assert_eq!(a["group"], b["group"]);
            assert_eq!(a["scenes"], b["scenes"]);
            assert!((f(&a["objective"]) - f(&b["objective"])).abs() < 1e-9, "{}: {a} vs {b}", c["id"]);
        }
        checked += 1;
    }
    assert_eq!(checked, scored.len());
}

/// The lowest `fitness[aggregation]` among the scored candidates (values, not ids: equal values may
/// come from different candidates).
fn lowest(events: &[Value], aggregation: &str) -> f64 {
    of_kind(events, "candidate").iter().filter_map(|c| c["fitness"][aggregation].as_f64()).fold(f64::INFINITY, f64::min)
}

#[test]
fn a_run_with_each_aggregation_selects_by_it_completes_and_resumes_to_the_same_end() {
    for aggregation in AGGREGATIONS.into_iter().filter(|a| *a != "pooled") {
        let tmp = tempfile::tempdir().unwrap();
        let line = format!("fitness = \"{aggregation}\"  ");
        let run = mock_run(tmp.path(), &[("fitness = \"pooled\"         ", &line)]);
        let events = journal(&run);
        let s = summary(&run);
        assert_eq!(s["status"], "completed", "{aggregation}");
        assert_eq!(s["fitness"], aggregation);
        // The elitist of the last generation has the lowest value of the aggregation.
        let generation = of_kind(&events, "generation").last().copied().unwrap().clone();
        assert_eq!(f(&generation["best_objective"]), lowest(&events, aggregation), "{aggregation}");
        // The validation values compared are the aggregation's on the val part.
        let pick = of_kind(&events, "final_pick")[0].clone();
        for (id, value) in pick["finalists"].as_array().unwrap().iter().zip(pick["values"].as_array().unwrap()) {
            let v = of_kind(&events, "validation").into_iter().find(|v| v["id"] == *id).unwrap();
            assert_eq!(v["fitness"][aggregation], *value, "{aggregation} {id}");
        }

        // Cut the journal before the final pick and resume (said with --allow-truncated: a journal
        // shorter than the run recorded is refused): the same pick, test and summary.
        let text = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
        let keep: Vec<&str> = text.lines().take_while(|l| !l.contains("\"event\":\"validation\"")).collect();
        assert!(keep.len() < text.lines().count());
        std::fs::write(run.join("events.jsonl"), keep.join("\n") + "\n").unwrap();
        std::fs::remove_file(run.join("summary.json")).unwrap();
        let o = common::trajevo(&["resume", "--allow-truncated", run.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(0), "{aggregation}: {}", common::stderr(&o));
        let again = summary(&run);
        for key in ["best_id", "best_fitness", "test_objective", "final_pick", "finalists", "evaluations"] {
            assert_eq!(again[key], s[key], "{aggregation}: {key}");
        }
        let after = journal(&run);
        assert_eq!(of_kind(&after, "llm").len(), of_kind(&events, "llm").len(), "no call made again");
        assert_eq!(of_kind(&after, "test").len(), 1);
    }
}

#[test]
fn the_published_protocol_picks_by_fitness_and_validation_on_the_fitness_part_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let run = mock_run(
        tmp.path(),
        &[("fitness_part = \"train\"", "fitness_part = \"val\"  "), ("validation = \"val\" ", "validation = \"none\"")],
    );
    let events = journal(&run);
    assert!(of_kind(&events, "validation").is_empty() && of_kind(&events, "finalist_test").is_empty());
    let pick = of_kind(&events, "final_pick")[0].clone();
    assert_eq!(pick["rule"], "fitness");
    let s = summary(&run);
    assert_eq!(s["best_id"], pick["id"]);
    assert_eq!(s["fitness_part"], "val");

    let cfg = common::quickstart(tmp.path(), &[("fitness_part = \"train\"", "fitness_part = \"val\"  ")]);
    let o = common::trajevo(&["run", cfg.to_str().unwrap(), "--dry-run"]);
    assert_eq!(o.status.code(), Some(2));
    let err = common::stderr(&o);
    assert!(err.contains("evolution.validation") && err.contains("\"none\""), "{err}");
}

/// The front by hand from the journal: (id, fitness, ms) of every scored candidate that no other
/// beats in both (a missing speed counts as infinitely slow).
fn front_by_hand(events: &[Value]) -> Vec<(String, f64, f64)> {
    let points: Vec<(String, f64, f64)> = of_kind(events, "candidate")
        .into_iter()
        .filter(|c| c["summary"].is_object())
        .map(|c| {
            let ms = c["ms_per_scene"].as_f64().unwrap_or(f64::INFINITY);
            (c["id"].as_str().unwrap().to_string(), f(&c["fitness"]["pooled"]), ms)
        })
        .collect();
    let beats = |a: &(String, f64, f64), b: &(String, f64, f64)| a.1 <= b.1 && a.2 <= b.2 && (a.1 < b.1 || a.2 < b.2);
    points.iter().filter(|p| !points.iter().any(|q| beats(q, p))).cloned().collect()
}

#[test]
fn a_pareto_run_selects_by_the_speed_front_and_the_report_and_export_show_it() {
    let tmp = tempfile::tempdir().unwrap();
    let run = mock_run(tmp.path(), &[("objective = \"j\"  ", "objective = \"pareto\"")]);
    let events = journal(&run);
    let s = summary(&run);
    assert_eq!(s["status"], "completed");
    assert_eq!(s["objective"], "pareto");

    // The summary's front is the journal's, computed here.
    let mut hand = front_by_hand(&events);
    hand.sort_by(|a, b| a.1.total_cmp(&b.1).then_with(|| a.0.cmp(&b.0)));
    let front: Vec<(String, f64)> = s["front"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["id"].as_str().unwrap().to_string(), f(&p["fitness"])))
        .collect();
    assert_eq!(front, hand.iter().map(|p| (p.0.clone(), p.1)).collect::<Vec<_>>());
    // The fastest within 5% of the best fitness, by hand.
    let best = hand.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let scored: Vec<&Value> = of_kind(&events, "candidate").into_iter().filter(|c| c["summary"].is_object()).collect();
    let fastest_ms = scored
        .iter()
        .filter(|c| f(&c["fitness"]["pooled"]) <= best * 1.05)
        .map(|c| c["ms_per_scene"].as_f64().unwrap_or(f64::INFINITY))
        .fold(f64::INFINITY, f64::min);
    assert_eq!(f(&s["fastest_within_5pct"]["ms_per_scene"]), fastest_ms);

    // CGES under pareto draws from the archive and the front of everything scored before the draw:
    // every front member of the candidates journaled before a draw is among its entries.
    for (at, e) in events.iter().enumerate().filter(|(_, e)| e["event"] == "cges") {
        let entries: Vec<&str> = e["archive"].as_array().unwrap().iter().filter_map(|a| a.as_str()).collect();
        for (id, _, _) in front_by_hand(&events[..at]) {
            assert!(
                entries.contains(&id.as_str()),
                "g{}: front member {id} not drawn from: {entries:?}",
                e["generation"]
            );
        }
    }

    // The report plots fitness against speed with both marks; export takes the fastest within 5%.
    let o = common::trajevo(&["report", run.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let html = std::fs::read_to_string(run.join("report.html")).unwrap();
    assert!(html.contains("Fitness against speed") && html.contains("fastest within 5%: ") && html.contains("best: "));
    let out = tmp.path().join("fast.py");
    let o =
        common::trajevo(&["export", run.to_str().unwrap(), "--fastest-within", "5%", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let id = s["fastest_within_5pct"]["id"].as_str().unwrap();
    let exported = std::fs::read_to_string(&out).unwrap();
    let code = std::fs::read_to_string(run.join("candidates").join(format!("{id}.py"))).unwrap();
    assert!(
        exported.ends_with(&code)
            && exported.contains(&format!("fastest candidate within 5.0% of the best fitness: {id}"))
    );
}
