//! The evaluator reproduces the reference protocol: scene counts (`docs/protocol.md`, Scenes) and the CVM / CVM-S figures
//! on every test split (`docs/protocol.md`, Reference figures, to ±0.005).

mod common;

use std::sync::Arc;
use std::time::Duration;

use trajevo_data::{Part, Split, load_split};
use trajevo_eval::{BASELINES, EvalTarget, Status};

/// `docs/protocol.md`: scenes per split and part.
const SCENE_COUNTS: [(Split, [usize; 3]); 5] = [
    (Split::Eth, [2785, 660, 70]),
    (Split::Hotel, [2594, 621, 301]),
    (Split::Univ, [2076, 530, 947]),
    (Split::Zara1, [2322, 605, 602]),
    (Split::Zara2, [2112, 501, 921]),
];

/// `docs/protocol.md`: (split, CVM minADE, minFDE, CVM-S minADE, minFDE) on the test parts.
const REFERENCE: [(Split, f64, f64, f64, f64); 6] = [
    (Split::Eth, 1.0139, 2.2369, 0.9246, 2.0158),
    (Split::Hotel, 0.3186, 0.6120, 0.2689, 0.5105),
    (Split::Univ, 0.5413, 1.2055, 0.5324, 1.1771),
    (Split::Zara1, 0.4240, 0.9499, 0.3620, 0.7647),
    (Split::Zara2, 0.3282, 0.7452, 0.2855, 0.6236),
    (Split::Sdd, 0.1882, 0.3795, 0.1620, 0.3166),
];

#[test]
fn scene_counts_match_the_reference() {
    let root = common::data_dir();
    let mut wrong = Vec::new();
    for (split, counts) in SCENE_COUNTS {
        for (part, expected) in Part::ALL.into_iter().zip(counts) {
            let got = load_split(&root, split, part).unwrap().len();
            if got != expected {
                wrong.push(format!("{split}/{part}: {got} scenes, expected {expected}"));
            }
        }
    }
    let sdd = load_split(&root, Split::Sdd, Part::Test).unwrap();
    if sdd.len() != 1638 || sdd.files.len() != 29 {
        wrong.push(format!("sdd/test: {} scenes in {} files, expected 1638 in 29", sdd.len(), sdd.files.len()));
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cvm_and_cvm_s_reproduce_the_published_figures() {
    let root = common::data_dir();
    let evaluator = Arc::new(common::evaluator(2, Duration::from_secs(120)));
    let cvm = BASELINES.iter().find(|b| b.name == "CVM").unwrap().source;
    let cvm_s = BASELINES.iter().find(|b| b.name == "CVM-S").unwrap().source;
    let mut wrong = Vec::new();
    for (split, ade, fde, ade_s, fde_s) in REFERENCE {
        let target = EvalTarget::new(split, Part::Test, load_split(&root, split, Part::Test).unwrap());
        for (name, source, want_ade, want_fde) in [("CVM", cvm, ade, fde), ("CVM-S", cvm_s, ade_s, fde_s)] {
            let report = evaluator.evaluate(source, &target).await.unwrap();
            assert_eq!(report.status(), Status::Ok, "{name} on {split}: {:?}", report.failure());
            let s = report.summary().unwrap();
            if (s.min_ade - want_ade).abs() > 0.005 || (s.min_fde - want_fde).abs() > 0.005 {
                wrong
                    .push(format!("{name} {split}: {:.4}/{:.4}, expected {want_ade}/{want_fde}", s.min_ade, s.min_fde));
            }
            assert_eq!(s.best_index_counts.iter().sum::<u64>() as usize, target.scenes.len());
        }
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}

#[tokio::test]
async fn linreg_matches_the_published_table() {
    // LinReg is deterministic and was not affected by the reference's defects: the published
    // two-decimal figures must come out (ETH 1.04/2.20, HOTEL 0.26/0.47).
    let root = common::data_dir();
    let evaluator = common::evaluator(1, Duration::from_secs(60));
    let linreg = BASELINES.iter().find(|b| b.name == "LinReg").unwrap().source;
    for (split, ade, fde) in [(Split::Eth, 1.04, 2.20), (Split::Hotel, 0.26, 0.47)] {
        let target = EvalTarget::new(split, Part::Test, load_split(&root, split, Part::Test).unwrap());
        let s = evaluator.evaluate(linreg, &target).await.unwrap().outcome.into_summary().unwrap();
        assert!((s.min_ade - ade).abs() < 0.006 && (s.min_fde - fde).abs() < 0.006, "{split}: {s:?}");
    }
}
