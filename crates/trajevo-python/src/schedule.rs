//! The order in which a candidate sees a split's scenes.
//!
//! Scenes of one data file are overlapping windows of the same tracks: a scene starting `d` frames
//! (1 ≤ d < 20) after another observes frames that are the other's future. A candidate that kept
//! every observation it was given could rebuild futures from later scenes. So scenes are delivered in
//! *rounds*: a scene is delivered only once every scene whose future it overlaps has been predicted
//! and committed (taken out of the child's reach by the worker). Scenes of different files never
//! share frames and share rounds freely.

/// Frames per window on the benchmark: windows whose start indices differ by less than this share
/// frames (a custom dataset's window is its own `obs_len + pred_len`).
#[cfg(test)]
pub(crate) const WINDOW: u32 = trajevo_types::SEQ_LEN as u32;

/// Rounds of scene indices (each round in ascending scene order). `origins[s]` is scene `s`'s
/// (file, start index among the file's distinct frames); `None` means unknown, and then every scene
/// gets its own round, which is always safe.
///
/// Invariant: for scenes `i`, `j` of one file with `0 < start_j - start_i < window`, `round(i) <
/// round(j)`. Each scene's round is the smallest that satisfies it, so the count of rounds is the
/// longest chain of overlapping windows in any file. `window` is the frames of one scene.
pub(crate) fn rounds(scenes: usize, origins: Option<&[(u32, u32)]>, window: u32) -> Vec<Vec<u32>> {
    let Some(origins) = origins else {
        return (0..scenes as u32).map(|s| vec![s]).collect();
    };
    assert_eq!(origins.len(), scenes, "one origin per scene");
    let mut order: Vec<u32> = (0..scenes as u32).collect();
    order.sort_by_key(|&s| (origins[s as usize], s));
    let mut round_of = vec![0u32; scenes];
    for (pos, &s) in order.iter().enumerate() {
        let (file, start) = origins[s as usize];
        let mut round = 0;
        // Earlier scenes of the same file within the window, walking back in sorted order.
        for &earlier in order[..pos].iter().rev() {
            let (f, st) = origins[earlier as usize];
            if f != file || start - st >= window {
                break;
            }
            // Same start (duplicated origin): treat as overlapping too.
            round = round.max(round_of[earlier as usize] + 1);
        }
        round_of[s as usize] = round;
    }
    let count = round_of.iter().max().map_or(0, |&r| r as usize + 1);
    let mut out = vec![Vec::new(); count];
    for s in 0..scenes {
        out[round_of[s] as usize].push(s as u32);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_of(rounds: &[Vec<u32>], s: u32) -> usize {
        rounds.iter().position(|r| r.contains(&s)).unwrap()
    }

    #[test]
    fn unknown_origins_give_one_scene_per_round() {
        assert_eq!(rounds(3, None, WINDOW), vec![vec![0], vec![1], vec![2]]);
    }

    #[test]
    fn overlapping_windows_of_one_file_are_ordered_and_files_share_rounds() {
        // File 0: starts 0, 1, 19, 20, 45; file 1: starts 0, 1.
        let origins = [(0, 0), (0, 1), (0, 19), (0, 20), (0, 45), (1, 0), (1, 1)];
        let r = rounds(origins.len(), Some(&origins), WINDOW);
        // 0 → 1 → 19 (overlaps 1, start 19-1 < 20) → 20 (overlaps 1 and 19); 45 overlaps nothing.
        assert_eq!(round_of(&r, 0), 0);
        assert_eq!(round_of(&r, 1), 1);
        assert_eq!(round_of(&r, 2), 2);
        assert_eq!(round_of(&r, 3), 3);
        assert_eq!(round_of(&r, 4), 0);
        assert_eq!(round_of(&r, 5), 0);
        assert_eq!(round_of(&r, 6), 1);
        // Every scene exactly once.
        let mut all: Vec<u32> = r.concat();
        all.sort();
        assert_eq!(all, (0..7).collect::<Vec<_>>());
    }

    #[test]
    fn invariant_holds_on_random_layouts() {
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for _ in 0..50 {
            let n = (next() % 60) as usize + 1;
            let origins: Vec<(u32, u32)> = (0..n).map(|_| ((next() % 3) as u32, (next() % 80) as u32)).collect();
            let r = rounds(n, Some(&origins), WINDOW);
            for i in 0..n {
                for j in 0..n {
                    let ((fi, si), (fj, sj)) = (origins[i], origins[j]);
                    if i != j && fi == fj && si <= sj && sj - si < WINDOW {
                        let (ri, rj) = (round_of(&r, i as u32), round_of(&r, j as u32));
                        assert!(ri != rj, "{origins:?}: scenes {i} and {j} share round {ri}");
                        if si < sj {
                            assert!(ri < rj, "{origins:?}: {i} after {j}");
                        }
                    }
                }
            }
        }
    }
}
