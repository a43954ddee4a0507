//! A team of helper threads that spin for the length of one pass and claim each op's parts as
//! soon as they are published.
//!
//! Why not rayon here: between two of a forward pass's 54 ops an idle rayon worker yields and
//! then sleeps, and on a machine whose other core runs anything at all (even nice-19 builds)
//! a yielding worker gets the core back only at a scheduler tick. Measured on a 2-core AVX2
//! EPYC with other sessions compiling: every op took as long on 2 threads as on 1.
//!
//! Parts are claimed from one counter tagged with the job's generation, so whoever is running
//! does the work: a helper that the scheduler holds up is not waited for unless it already took
//! a part, and one that comes late finds nothing left (and never touches a finished job).
//! Waits spin briefly and then yield, in case a helper and the leader share a core.

use std::cell::{Cell, UnsafeCell};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

/// A job: called once per part index.
type Job = *const (dyn Fn(usize) + Sync + 'static);

/// Spins before a wait starts yielding the core.
const SPINS: u32 = 1 << 12;

struct Shared {
    /// A pass runs: helpers spin (then yield) instead of parking.
    active: AtomicBool,
    /// The job's generation (high 32 bits) and the next part to claim (low 32 bits).
    state: AtomicU64,
    /// Parts of the current job.
    parts: AtomicUsize,
    /// Parts of the current job finished.
    finished: AtomicUsize,
    /// A helper's part panicked.
    panicked: AtomicBool,
    /// The current job; valid while any of its parts is claimed and unfinished.
    job: UnsafeCell<Job>,
}

// SAFETY: `job` is written only by the leader (who holds `Team::busy`) before the release-store
// of `state` that publishes it, and read only after claiming one of its parts, which keeps it
// alive (the leader waits for every part); the job it points to is `Sync`.
unsafe impl Sync for Shared {}
unsafe impl Send for Shared {}

impl Shared {
    /// Claims the next part of generation `generation`'s job, if any is left.
    fn claim(&self, generation: u64) -> Option<usize> {
        let mut v = self.state.load(Ordering::Acquire);
        loop {
            let next = (v & 0xffff_ffff) as usize;
            if v >> 32 != generation || next >= self.parts.load(Ordering::Acquire) {
                return None;
            }
            match self
                .state
                .compare_exchange_weak(v, v + 1, Ordering::AcqRel, Ordering::Acquire)
            {
                Ok(_) => return Some(next),
                Err(now) => v = now,
            }
        }
    }

    /// Runs parts of generation `generation`'s job until none is left. A part that panics
    /// still counts as finished (the panic hook has reported it), so no wait hangs on it.
    fn work(&self, generation: u64) {
        while let Some(i) = self.claim(generation) {
            // SAFETY: published before the generation (acquired by the claim); part i is
            // unfinished, so the leader keeps the job alive.
            let job = unsafe { *self.job.get() };
            let run = std::panic::AssertUnwindSafe(|| unsafe { (*job)(i) });
            if std::panic::catch_unwind(run).is_err() {
                self.panicked.store(true, Ordering::Release);
            }
            self.finished.fetch_add(1, Ordering::AcqRel);
        }
    }
}

struct Team {
    shared: Arc<Shared>,
    helpers: Vec<std::thread::Thread>,
    /// Held by the one pass the team works for.
    busy: Mutex<()>,
}

thread_local! {
    /// Set on the thread running a pass with the team.
    static LEADER: Cell<bool> = const { Cell::new(false) };
}

fn team() -> &'static Team {
    static TEAM: OnceLock<Team> = OnceLock::new();
    TEAM.get_or_init(|| {
        let shared = Arc::new(Shared {
            active: AtomicBool::new(false),
            state: AtomicU64::new(0),
            parts: AtomicUsize::new(0),
            finished: AtomicUsize::new(0),
            panicked: AtomicBool::new(false),
            job: UnsafeCell::new(std::ptr::null::<fn(usize)>() as Job),
        });
        let n = super::super::engine::thread_count().saturating_sub(1);
        let helpers = (1..=n)
            .map(|member| {
                let shared = shared.clone();
                std::thread::Builder::new()
                    .name(format!("facesolve-native-team-{member}"))
                    .spawn(move || helper(&shared))
                    .expect("spawning a native engine team thread")
                    .thread()
                    .clone()
            })
            .collect();
        Team {
            shared,
            helpers,
            busy: Mutex::new(()),
        }
    })
}

fn helper(shared: &Shared) {
    let mut idle = 0u32;
    loop {
        let v = shared.state.load(Ordering::Acquire);
        if ((v & 0xffff_ffff) as usize) < shared.parts.load(Ordering::Acquire) {
            shared.work(v >> 32);
            idle = 0;
        } else if shared.active.load(Ordering::Acquire) {
            idle = idle.saturating_add(1);
            if idle < SPINS {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        } else {
            idle = 0;
            // Unparked when a pass starts; spurious wake-ups loop back here.
            std::thread::park();
        }
    }
}

/// Runs `f` with the team working for it (see [`run`]); if the team has no helpers or works
/// for another pass, `f` runs without it.
pub(crate) fn lead<R>(f: impl FnOnce() -> R) -> R {
    let t = team();
    if t.helpers.is_empty() || LEADER.with(|l| l.get()) {
        return f();
    }
    let Ok(_busy) = t.busy.try_lock() else {
        return f();
    };
    struct End<'a>(&'a Team);
    impl Drop for End<'_> {
        fn drop(&mut self) {
            self.0.shared.active.store(false, Ordering::Release);
            LEADER.with(|l| l.set(false));
        }
    }
    t.shared.active.store(true, Ordering::Release);
    for h in &t.helpers {
        h.unpark();
    }
    LEADER.with(|l| l.set(true));
    let _end = End(t);
    f()
}

/// Members of the team the calling thread leads (1 if it leads none).
pub(crate) fn members() -> usize {
    if LEADER.with(|l| l.get()) {
        team().helpers.len() + 1
    } else {
        1
    }
}

/// Calls `job(i)` for every part i in 0..parts, on whichever members of the team the calling
/// thread leads claim them (the caller too), and returns when all are done. Only call it where
/// [`members`] > 1.
pub(crate) fn run(parts: usize, job: &(dyn Fn(usize) + Sync)) {
    let t = team();
    debug_assert!(LEADER.with(|l| l.get()));
    assert!(parts < 1 << 32);
    let s = &t.shared;
    // SAFETY: the lifetime is erased only for the helpers, and `Wait` below keeps this frame
    // (and so `job`) alive until every claimed part has finished, even if the caller panics.
    let erased: Job =
        unsafe { std::mem::transmute::<*const (dyn Fn(usize) + Sync + '_), Job>(job) };
    let generation = (s.state.load(Ordering::Acquire) >> 32) + 1;
    s.finished.store(0, Ordering::Relaxed);
    s.parts.store(parts, Ordering::Relaxed);
    // SAFETY: only the leader writes the job, and no helper reads it before claiming a part of
    // the generation published below.
    unsafe { *s.job.get() = erased };
    s.state.store(generation << 32, Ordering::Release);
    struct Wait<'a>(&'a Shared, usize);
    impl Drop for Wait<'_> {
        fn drop(&mut self) {
            // No part may start after this: close the job, then wait for the claimed ones.
            let closed = self.0.state.fetch_or(0xffff_ffff, Ordering::AcqRel);
            let claimed = ((closed & 0xffff_ffff) as usize).min(self.1);
            let mut spins = 0u32;
            while self.0.finished.load(Ordering::Acquire) < claimed {
                spins = spins.saturating_add(1);
                if spins < SPINS {
                    std::hint::spin_loop();
                } else {
                    std::thread::yield_now();
                }
            }
        }
    }
    let wait = Wait(s, parts);
    s.work(generation);
    drop(wait);
    if s.panicked.swap(false, Ordering::AcqRel) {
        panic!("a native engine kernel panicked on the team");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every part runs exactly once, job after job (the generation tag keeps a late helper
    /// out of the next job), and a panicking part is reported without hanging the wait.
    #[test]
    fn parts_run_once_and_panics_surface() {
        let counts: Vec<AtomicUsize> = (0..257).map(|_| AtomicUsize::new(0)).collect();
        let led = lead(|| {
            if members() < 2 {
                return false;
            }
            for round in 1..=200 {
                let parts = 1 + round % 257;
                run(parts, &|i| {
                    counts[i].fetch_add(1, Ordering::Relaxed);
                });
                for (i, c) in counts.iter().enumerate().take(parts) {
                    assert_eq!(c.swap(0, Ordering::Relaxed), 1, "round {round}, part {i}");
                }
            }
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                run(64, &|i| assert_ne!(i, 37, "part 37 fails on purpose"))
            }));
            assert!(r.is_err());
            true
        });
        if !led {
            eprintln!("one thread (or the team busy): nothing to check");
        }
    }
}
