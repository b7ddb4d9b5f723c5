//! A map whose values are computed once per key: the first caller of a key computes its value, and
//! callers that come while it does wait for it and share it. A computation that fails leaves the key
//! empty, so the next caller tries again.

use std::collections::HashMap;
use std::future::Future;
use std::hash::Hash;
use std::sync::{Arc, Mutex};

use tokio::sync::OnceCell;

pub struct OnceMap<K, V> {
    cells: Mutex<HashMap<K, Arc<OnceCell<V>>>>,
}

impl<K, V> Default for OnceMap<K, V> {
    fn default() -> Self {
        OnceMap { cells: Mutex::new(HashMap::new()) }
    }
}

impl<K: Eq + Hash, V: Clone> OnceMap<K, V> {
    /// The value of `key`, computed by `init` unless it is (being) computed already; with whether this
    /// call computed it.
    pub async fn get_or_try_init<E, F, Fut>(&self, key: K, init: F) -> Result<(V, bool), E>
    where
        F: FnOnce() -> Fut,
        Fut: Future<Output = Result<V, E>>,
    {
        // The map's lock is held only to find the cell, never across the computation.
        let cell = self.cells.lock().expect("once-map lock").entry(key).or_default().clone();
        let mut computed_here = false;
        let value = cell
            .get_or_try_init(|| {
                computed_here = true;
                init()
            })
            .await?
            .clone();
        Ok((value, computed_here))
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::time::Duration;

    use super::*;

    #[tokio::test(start_paused = true)]
    async fn concurrent_callers_of_a_key_share_one_computation() {
        let map: OnceMap<&str, u32> = OnceMap::default();
        let runs = AtomicUsize::new(0);
        let compute = |v: u32| {
            let runs = &runs;
            move || async move {
                runs.fetch_add(1, Ordering::SeqCst);
                tokio::time::sleep(Duration::from_secs(1)).await;
                Ok::<_, ()>(v)
            }
        };
        let (a, b, c) = tokio::join!(
            map.get_or_try_init("k", compute(1)),
            map.get_or_try_init("k", compute(2)),
            map.get_or_try_init("other", compute(3)),
        );
        assert_eq!(runs.load(Ordering::SeqCst), 2);
        let (a, b) = (a.unwrap(), b.unwrap());
        assert_eq!((a.0, b.0), (1, 1));
        assert!(a.1 != b.1, "exactly one of them computed it");
        assert_eq!(c.unwrap(), (3, true));
        assert_eq!(map.get_or_try_init("k", compute(9)).await.unwrap(), (1, false));
    }

    #[tokio::test]
    async fn a_failed_computation_is_tried_again() {
        let map: OnceMap<u8, u32> = OnceMap::default();
        assert_eq!(map.get_or_try_init(0, || async { Err::<u32, _>("no") }).await, Err("no"));
        assert_eq!(map.get_or_try_init(0, || async { Ok::<_, &str>(5) }).await, Ok((5, true)));
    }
}
