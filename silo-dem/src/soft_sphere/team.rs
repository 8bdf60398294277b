//! The engine's worker threads: a rayon pool, and a team that runs the passes of a step on the
//! pool's threads with little delay.
//!
//! A step makes two or three short parallel passes (tens to hundreds of microseconds each). A
//! rayon worker that finds no work yields a few dozen times and then sleeps, and waking it costs
//! tens of microseconds on a virtual machine, which a two-thread step paid at almost every pass
//! (measured: the second thread started the gather pass 17 us late on average, of a 72 us pass).
//! So while a loop of steps runs ([`Workers::run`]), the other threads of the pool stay in
//! a helper loop: they spin for the next pass, then yield, and only after milliseconds without
//! one do they sleep briefly.
//!
//! Each thread owns an equal range of every pass's items and takes them in order; one that has
//! finished its own takes the last items of another's. So a thread works on the same grains
//! pass after pass and step after step, and they stay in its core's cache, while the threads
//! still finish together. Which thread runs an item changes nothing in the results: every item
//! writes only its own output, and the outputs are returned in item order.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering::*};
use std::time::{Duration, Instant};

use rayon::prelude::*;

/// A pass of `n` items as the team sees it: a call per item index.
type Job<'a> = &'a (dyn Fn(usize) + Sync);

/// How long a helper spins for the next pass before it yields, and yields before it naps.
const SPIN: Duration = Duration::from_micros(200);
const YIELD: Duration = Duration::from_millis(5);
/// How long a helper naps between looks once it has waited longer than [`YIELD`].
const NAP: Duration = Duration::from_micros(200);

/// A range of items `lo..hi` in one word: `lo` in the high 32 bits, `hi` in the low ones.
fn range(lo: usize, hi: usize) -> u64 {
    ((lo as u64) << 32) | hi as u64
}

/// The team's shared state.
pub(crate) struct Team {
    /// the passes started so far
    pass: AtomicU64,
    /// per thread (0: the one that runs [`Team::run`], then the helpers), the items of the
    /// pass it has not claimed yet, as [`range`]s
    todo: Vec<AtomicU64>,
    /// the pass: points at a [`Job`] on the stack of the thread that runs [`Team::run`], valid
    /// while an item of the pass is unfinished
    job: AtomicPtr<()>,
    /// items finished
    done: AtomicUsize,
    /// threads in [`Team::help`] now
    helpers: AtomicUsize,
    /// tells the helpers to leave
    stop: AtomicBool,
    /// the first panic of an item, passed on by [`Team::run`]
    panic: Mutex<Option<Box<dyn Any + Send>>>,
    /// a pass is under way (a pass started from inside one runs on its thread alone)
    busy: AtomicBool,
}

impl Team {
    /// A team of `threads` threads.
    fn new(threads: usize) -> Team {
        Team {
            pass: AtomicU64::new(0),
            todo: (0..threads).map(|_| AtomicU64::new(0)).collect(),
            job: AtomicPtr::new(std::ptr::null_mut()),
            done: AtomicUsize::new(0),
            helpers: AtomicUsize::new(0),
            stop: AtomicBool::new(false),
            panic: Mutex::new(None),
            busy: AtomicBool::new(false),
        }
    }

    /// Runs `job(i)` for i in 0..n, on this thread and on the helpers, and returns when every
    /// item has finished. A panic in an item is passed on once all have finished.
    fn run(&self, n: usize, job: Job) {
        assert!(
            n < u32::MAX as usize,
            "a pass of {n} items is too long for the team"
        );
        let job: *const Job = &job;
        // the job is stored before the ranges: a thread that claims an item from them reads
        // the job afterwards, so it runs this pass's item (even a helper that read a range of
        // the last pass, if the range is the same)
        self.job.store(job as *mut (), SeqCst);
        self.done.store(0, SeqCst);
        let t = self.todo.len();
        for (r, todo) in self.todo.iter().enumerate() {
            todo.store(range(r * n / t, (r + 1) * n / t), SeqCst);
        }
        self.pass.fetch_add(1, SeqCst);
        self.work(0);
        // after this no helper is inside an item of the pass, and none starts one: every item
        // has been claimed
        let mut spins = 0u32;
        while self.done.load(SeqCst) < n {
            spins += 1;
            if spins % (1 << 12) == 0 {
                std::thread::yield_now();
            } else {
                std::hint::spin_loop();
            }
        }
        if let Some(p) = self.panic.lock().unwrap_or_else(|e| e.into_inner()).take() {
            resume_unwind(p);
        }
    }

    /// Claims an item: the first of thread `me`'s own, else the last of another's.
    fn claim(&self, me: usize) -> Option<usize> {
        let t = self.todo.len();
        for r in (0..t).map(|k| (me + k) % t) {
            let todo = &self.todo[r];
            let mut c = todo.load(SeqCst);
            loop {
                let (lo, hi) = ((c >> 32) as usize, (c & u32::MAX as u64) as usize);
                if lo >= hi {
                    break;
                }
                let (next, item) = if r == me {
                    (range(lo + 1, hi), lo)
                } else {
                    (range(lo, hi - 1), hi - 1)
                };
                match todo.compare_exchange(c, next, SeqCst, SeqCst) {
                    Ok(_) => return Some(item),
                    Err(now) => c = now,
                }
            }
        }
        None
    }

    /// Claims and runs items of the pass as thread `me` until none is left.
    fn work(&self, me: usize) {
        while let Some(i) = self.claim(me) {
            // SAFETY: the claim of item i succeeded, so some item of the current pass was
            // unclaimed when it did: `run` has not returned, and `job`, stored before the
            // ranges were, points at its live `Job` (a new pass stores its own only after every
            // item of this one has finished)
            let job: Job = unsafe { *(self.job.load(SeqCst) as *const Job) };
            if let Err(p) = catch_unwind(AssertUnwindSafe(|| job(i))) {
                self.panic
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .get_or_insert(p);
            }
            self.done.fetch_add(1, SeqCst);
        }
    }

    /// Helps with every pass as thread `me` (1 and up) until `stop`.
    fn help(&self, me: usize) {
        self.helpers.fetch_add(1, SeqCst);
        let mut seen = self.pass.load(SeqCst);
        'passes: while !self.stop.load(SeqCst) {
            let idle = Instant::now();
            let mut spins = 0u32;
            loop {
                let pass = self.pass.load(SeqCst);
                if pass != seen {
                    seen = pass;
                    self.work(me);
                    continue 'passes;
                }
                if self.stop.load(SeqCst) {
                    break 'passes;
                }
                spins += 1;
                if spins % 64 != 0 {
                    std::hint::spin_loop();
                    continue;
                }
                let waited = idle.elapsed();
                if waited < SPIN {
                    std::hint::spin_loop();
                } else if waited < YIELD {
                    std::thread::yield_now();
                } else {
                    std::thread::sleep(NAP);
                }
            }
        }
        self.helpers.fetch_sub(1, SeqCst);
    }
}

/// The engine's worker threads.
pub struct Workers {
    pool: rayon::ThreadPool,
    team: Team,
    /// a [`Workers::run`] is under way
    running: AtomicBool,
}

impl Workers {
    /// A pool of `threads` threads.
    pub fn new(threads: usize) -> Result<Workers, rayon::ThreadPoolBuildError> {
        Ok(Workers {
            pool: rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()?,
            team: Team::new(threads),
            running: AtomicBool::new(false),
        })
    }

    /// Threads in the pool.
    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }

    /// Runs `f` on a thread of the pool while the pool's other threads help with the passes
    /// that `f` starts (a loop of steps). Inside another `run` it just calls `f`.
    pub fn run<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        if self.running.swap(true, SeqCst) {
            return f();
        }
        let helpers = self.threads() - 1;
        let r = self.pool.install(|| {
            self.team.stop.store(false, SeqCst);
            rayon::scope(|s| {
                for me in 1..=helpers {
                    s.spawn(move |_| self.team.help(me));
                }
                let r = catch_unwind(AssertUnwindSafe(f));
                self.team.stop.store(true, SeqCst);
                r
            })
        });
        self.running.store(false, SeqCst);
        r.unwrap_or_else(|p| resume_unwind(p))
    }

    /// Runs `f` on a thread of the pool (its parallel passes then start from a worker).
    pub(crate) fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        self.pool.install(f)
    }

    /// `f` applied to every item, in parallel, the results in item order: on the team while a
    /// [`Workers::run`] has helpers, else with rayon on the pool.
    pub(crate) fn map<T: Send, R: Send>(
        &self,
        items: Vec<T>,
        f: impl Fn(T) -> R + Sync + Send,
    ) -> Vec<R> {
        if self.team.helpers.load(SeqCst) == 0 {
            return self.pool.install(|| items.into_par_iter().map(f).collect());
        }
        if self.team.busy.swap(true, SeqCst) {
            return items.into_iter().map(f).collect();
        }
        let n = items.len();
        let items: Vec<Mutex<Option<T>>> = items.into_iter().map(|t| Mutex::new(Some(t))).collect();
        let out: Vec<Mutex<Option<R>>> = (0..n).map(|_| Mutex::new(None)).collect();
        let job = |i: usize| {
            let t = items[i]
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .take()
                .expect("each item is claimed once");
            let r = f(t);
            *out[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
        };
        let done = catch_unwind(AssertUnwindSafe(|| self.team.run(n, &job)));
        self.team.busy.store(false, SeqCst);
        if let Err(p) = done {
            resume_unwind(p);
        }
        out.into_iter()
            .map(|r| {
                r.into_inner()
                    .unwrap_or_else(|e| e.into_inner())
                    .expect("every item has run")
            })
            .collect()
    }
}

/// The driver runs its loops of steps on the workers through this ([`Workers::run`]).
impl crate::backend::Threads for Workers {
    fn run_dyn(&self, f: &mut (dyn FnMut() + Send)) {
        self.run(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Waits until the helper is in (it may start late), so that the team is used; returns the
    /// helpers in.
    fn helpers_in(w: &Workers) -> usize {
        let t = Instant::now();
        while w.team.helpers.load(SeqCst) == 0 && t.elapsed() < Duration::from_secs(5) {
            std::thread::yield_now();
        }
        w.team.helpers.load(SeqCst)
    }

    #[test]
    fn a_pass_on_the_team_gives_the_items_results_in_order_whoever_runs_them() {
        let w = Workers::new(2).unwrap();
        let serial: Vec<u64> = (0..1000u64).map(|i| i * i + 7).collect();
        let (on_team, helpers) = w.run(|| {
            let helpers = helpers_in(&w);
            let mut all = Vec::new();
            for _ in 0..200 {
                all = w.map((0..1000u64).collect(), |i| i * i + 7);
            }
            (all, helpers)
        });
        assert_eq!(helpers, 1);
        assert_eq!(on_team, serial);
        // after the run the helpers have left, and rayon does the work
        assert_eq!(w.team.helpers.load(SeqCst), 0);
        assert_eq!(w.map((0..1000u64).collect(), |i| i * i + 7), serial);
    }

    #[test]
    fn a_panic_in_an_item_reaches_the_caller_after_every_item_has_finished() {
        let w = Workers::new(2).unwrap();
        let finished = AtomicUsize::new(0);
        let r = catch_unwind(AssertUnwindSafe(|| {
            w.run(|| {
                assert_eq!(helpers_in(&w), 1);
                w.map((0..64usize).collect(), |i| {
                    if i == 10 {
                        panic!("item {i}");
                    }
                    finished.fetch_add(1, SeqCst);
                })
            })
        }));
        assert!(r.is_err());
        assert_eq!(finished.load(SeqCst), 63);
        // the workers still work
        assert_eq!(w.run(|| w.map(vec![1, 2, 3], |i| 2 * i)), vec![2, 4, 6]);
    }
}
