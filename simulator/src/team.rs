//! The threads of a step: each thread owns one fixed range of grains in
//! every pass and every step.
//!
//! A step runs three passes over the grains (drift, pair forces, gather and
//! kick). Shared out dynamically (work stealing), a grain's data would be
//! written by one core in one pass and read by the other in the next, and
//! its cache lines would cross between the cores' caches several times a
//! step: measured on the 3D sheared 8 000 cell, the pair pass took 39 % more
//! cycles on two threads than on one. A [`Team`] gives thread `t` the grains
//! `bounds[t]..bounds[t + 1]` in every pass ([`rayon::ThreadPool::broadcast`]
//! runs one job on each thread, by index), so a grain stays in one core's
//! cache. The bounds are whole [`crate::system::CHUNK`]s of grains balanced by
//! their listed pairs, set at each neighbour-list build; results do not
//! depend on them (every sum runs over fixed chunks in a fixed order).

use std::sync::{Arc, Mutex};

/// The worker threads and their ranges of grains.
#[derive(Clone, Debug)]
pub struct Team {
    /// Worker pool (`None`: one thread, every pass runs inline).
    pool: Option<Arc<rayon::ThreadPool>>,
    /// Grain ranges: thread `t` owns `bounds[t]..bounds[t + 1]`.
    bounds: Vec<usize>,
}

impl Team {
    /// A team of `threads` threads (`1`: none started) over `n` grains,
    /// split evenly until [`Team::balance`] is called.
    ///
    /// # Errors
    /// The thread pool's, in words.
    pub fn new(threads: usize, n: usize, chunk: usize) -> Result<Self, String> {
        let pool = if threads <= 1 {
            None
        } else {
            Some(Arc::new(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map_err(|e| format!("cannot start {threads} threads: {e}"))?,
            ))
        };
        let mut team = Team {
            pool,
            bounds: Vec::new(),
        };
        team.balance(n, chunk, |_| 1);
        Ok(team)
    }

    /// Threads of the team.
    pub fn threads(&self) -> usize {
        self.pool.as_ref().map_or(1, |p| p.current_num_threads())
    }

    /// Whether the passes run on worker threads.
    pub fn parallel(&self) -> bool {
        self.pool.is_some()
    }

    /// Grain ranges, `threads() + 1` bounds from `0` to `n`.
    pub fn bounds(&self) -> &[usize] {
        &self.bounds
    }

    /// Sets the ranges: whole chunks of `chunk` grains (the last may be
    /// short), the chunks' total `weight(grain)` as even as chunk
    /// boundaries allow.
    pub fn balance(&mut self, n: usize, chunk: usize, weight: impl Fn(usize) -> u64) {
        let threads = self.threads();
        let chunk = chunk.max(1);
        let nchunks = n.div_ceil(chunk);
        // Weight before each chunk boundary.
        let mut before = Vec::with_capacity(nchunks + 1);
        let mut total = 0u64;
        before.push(0);
        for c in 0..nchunks {
            total += (c * chunk..((c + 1) * chunk).min(n))
                .map(&weight)
                .sum::<u64>();
            before.push(total);
        }
        self.bounds.clear();
        self.bounds.push(0);
        for t in 1..threads {
            let target = total * t as u64 / threads as u64;
            // The first boundary at or past the target, or the one before
            // it if that is nearer.
            let c = before.partition_point(|&w| w < target).min(nchunks);
            let c = if c > 0 && target - before[c - 1] < before[c].saturating_sub(target) {
                c - 1
            } else {
                c
            };
            let last = *self.bounds.last().unwrap_or(&0);
            self.bounds.push((c * chunk).min(n).max(last));
        }
        self.bounds.push(n);
    }

    /// Runs `f(t)` for every thread `t` of the team, each on its own
    /// thread (inline for one thread), and returns when all have.
    pub fn run(&self, f: impl Fn(usize) + Sync) {
        match &self.pool {
            None => f(0),
            Some(pool) => {
                pool.broadcast(|ctx| f(ctx.index()));
            }
        }
    }

    /// The way into the team's pool ([`Entry::install`]): a handle that
    /// holds no borrow of the team (nor allocates), so that what runs
    /// inside may change the team's owner.
    pub fn entry(&self) -> Entry {
        Entry(self.pool.clone())
    }

    /// `s` cut into the threads' parts, `scale` elements per grain.
    pub fn split<'a, T>(&self, s: &'a mut [T], scale: usize) -> Parts<&'a mut [T]> {
        self.split_at(s, |g| g * scale)
    }

    /// `s` cut into the threads' parts at `offset(bound)` for each inner
    /// bound (an increasing map of grain indices to indices of `s`; an
    /// inner bound may be `n`, past the last whole chunk: a per-chunk
    /// slice takes `bound.div_ceil(chunk)`).
    pub fn split_at<'a, T>(
        &self,
        mut s: &'a mut [T],
        offset: impl Fn(usize) -> usize,
    ) -> Parts<&'a mut [T]> {
        let mut parts = Vec::with_capacity(self.bounds.len() - 1);
        let mut done = offset(self.bounds[0]);
        let skip = done.min(s.len());
        s = &mut std::mem::take(&mut s)[skip..];
        for &b in &self.bounds[1..self.bounds.len() - 1] {
            let at = offset(b).saturating_sub(done).min(s.len());
            let (a, rest) = std::mem::take(&mut s).split_at_mut(at);
            parts.push(a);
            s = rest;
            done += at;
        }
        parts.push(s);
        Parts(parts)
    }
}

/// The way into a [`Team`]'s pool ([`Team::entry`]).
#[derive(Clone, Debug)]
pub struct Entry(Option<Arc<rayon::ThreadPool>>);

impl Entry {
    /// Runs `f` on the team's pool (inline for one thread): the passes
    /// [`Team::run`] starts from inside it are broadcast from a worker,
    /// which takes its own share.
    pub fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        match &self.0 {
            None => f(),
            Some(pool) => pool.install(f),
        }
    }
}

/// One value per thread of a [`Team`] (its part of a slice, say), zipped
/// with others and handed out with [`Parts::into_shares`].
#[derive(Debug)]
pub struct Parts<T>(Vec<T>);

impl<T> Parts<T> {
    /// The parts paired with another team's parts, thread by thread.
    pub fn zip<U>(self, other: Parts<U>) -> Parts<(T, U)> {
        Parts(self.0.into_iter().zip(other.0).collect())
    }

    /// One part per thread, each to be taken once by its thread.
    pub fn into_shares(self) -> Shares<T> {
        Shares(self.0.into_iter().map(|p| Mutex::new(Some(p))).collect())
    }
}

/// The threads' parts, each taken once by its thread ([`Shares::take`]).
#[derive(Debug)]
pub struct Shares<T>(Vec<Mutex<Option<T>>>);

impl<T> Shares<T> {
    /// Thread `t`'s part (`None` if taken already or out of range).
    pub fn take(&self, t: usize) -> Option<T> {
        self.0
            .get(t)?
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_are_whole_chunks_balanced_by_weight() {
        let mut team = Team::new(2, 1000, 100).expect("pool");
        assert_eq!(team.bounds(), &[0, 500, 1000]);
        // Three times the weight in the first 200 grains: 600 of 1400
        // before 200, 700 before 300.
        team.balance(1000, 100, |g| if g < 200 { 3 } else { 1 });
        assert_eq!(team.bounds(), &[0, 300, 1000]);
        // A tie (all the weight in one chunk) goes to the later boundary.
        team.balance(1000, 100, |g| u64::from(g >= 900));
        assert_eq!(team.bounds(), &[0, 1000, 1000]);
        // Fewer chunks than threads: empty ranges, still increasing.
        let mut three = Team::new(3, 50, 100).expect("pool");
        three.balance(50, 100, |_| 1);
        assert_eq!(three.bounds(), &[0, 0, 50, 50]);
        // A per-chunk slice: the one short chunk goes with its grains.
        let mut per_chunk = [7u8];
        let shares = three
            .split_at(&mut per_chunk, |g| g.div_ceil(100))
            .into_shares();
        let lens: Vec<usize> = (0..3)
            .map(|t| shares.take(t).map_or(9, |p| p.len()))
            .collect();
        assert_eq!(lens, [0, 1, 0]);
        let one = Team::new(1, 10, 4).expect("inline");
        assert_eq!(one.bounds(), &[0, 10]);
    }

    #[test]
    fn parts_cover_the_slice_in_order_and_each_thread_gets_its_own() {
        let team = Team::new(2, 10, 4).expect("pool");
        let mut v: Vec<usize> = (0..20).collect();
        let mut w: Vec<usize> = (0..10).collect();
        let (bounds, shares) = (
            team.bounds().to_vec(),
            team.split(&mut v, 2)
                .zip(team.split(&mut w, 1))
                .into_shares(),
        );
        let seen = Mutex::new(Vec::new());
        team.run(|t| {
            let (a, b) = shares.take(t).expect("a part per thread");
            assert_eq!(b.first().copied(), Some(bounds[t]));
            assert_eq!(a.len(), 2 * b.len());
            for x in a.iter_mut() {
                *x += 100;
            }
            seen.lock().unwrap().push(t);
        });
        let mut seen = seen.into_inner().unwrap();
        seen.sort_unstable();
        assert_eq!(seen, vec![0, 1]);
        assert!(shares.take(0).is_none(), "a part is taken once");
        drop(shares);
        assert!(v.iter().enumerate().all(|(k, &x)| x == k + 100));
    }
}
