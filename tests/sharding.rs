//! One candidate on every core: with idle workers, a candidate's scenes are split into contiguous
//! shards, one per worker, and merged scene by scene. The figures, the histogram and a failure's scene
//! must be exactly those of one worker.

mod common;

use std::time::Duration;

use trajevo_data::{Part, Split, load_split};
use trajevo_eval::EvalTarget;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sharded_candidate_scores_exactly_as_on_one_worker() {
    let data = common::data_dir();
    let target = EvalTarget::new(Split::Zara1, Part::Test, load_split(&data, Split::Zara1, Part::Test).unwrap());
    let cvm_s = common::repo_file("python/baselines/cvm_s.py");
    let one = common::evaluator(1, Duration::from_secs(60));
    let two = common::evaluator(2, Duration::from_secs(60));
    let a = one.evaluate(&cvm_s, &target).await.unwrap();
    let b = two.evaluate(&cvm_s, &target).await.unwrap();
    let (sa, sb) = (a.summary().expect("scored"), b.summary().expect("scored"));
    assert_eq!(sa, sb, "sharded figures differ from one worker's");
    // Two shards had to run, each in its own rounds.
    assert!(b.rounds > a.rounds, "not sharded: {} rounds vs {}", b.rounds, a.rounds);

    // A failure in the second half is reported with the scene number one worker gives.
    let failing = "import numpy as np\ndef predict_trajectory(t):\n    if len(t) == 9:\n        raise ValueError('nine agents')\n    return np.zeros((20, len(t), 12, 2))\n";
    let fa = one.evaluate(failing, &target).await.unwrap().outcome.into_failure().expect("fails");
    let fb = two.evaluate(failing, &target).await.unwrap().outcome.into_failure().expect("fails");
    assert_eq!(fa, fb);
    // The first nine-agent scene of ZARA1 test is in the second shard: its number had to be mapped back.
    let scene: usize = fa.message.strip_prefix("scene ").and_then(|r| r.split(':').next()).unwrap().parse().unwrap();
    assert!(scene >= target.scenes.len() / 2, "{fa:?}");
}
