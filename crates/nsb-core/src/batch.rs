//! Many controllers over one shared [`Model`], stepped together (in parallel with rayon): a
//! parameter sweep or a fleet of simulated arms in one call, like Pinocchio's `ModelPool` /
//! `rneaInParallel` and MuJoCo's `rollout`.
//!
//! Each member is an ordinary [`Controller`] (its own parameters, `Data` and state) holding the
//! same `Arc<Model>`, so a batch step is bit for bit the members' own steps. A batch step is
//! all-or-nothing: every member's input is checked before any member steps, and if a member's
//! step fails numerically every member is put back as it was.
//!
//! A batch has at most [`MAX_MEMBERS`] members and asks for at most [`MAX_THREADS`] threads,
//! and runs no more threads than members; its per-member buffers are reserved fallibly before
//! any member is built, so a batch too large for the memory is an error naming `n`, not an
//! abort (issue 27, items 4 and 5).
//!
//! The thread pool is built once, at construction; the step itself allocates no buffer (the
//! rollback copies and error slots are preallocated). With one thread the members are stepped in
//! the caller's thread, without rayon at all, and a step allocates nothing. With `threads = T`
//! the pool has `T − 1` workers: the members stand in one queue (behind a mutex), from which the
//! calling thread takes from the front while the workers (rayon scope spawns) take from the
//! back, each take `⌈left / 2T⌉` consecutive members (guided self-scheduling: large takes
//! first, single members at the end), so a worker that starts late or runs slow takes fewer and
//! the threads finish within about one member of each other; the caller then waits for the
//! workers' last takes spinning rather than asleep (on a VM, waking a sleeping thread costs tens
//! of µs), for at most 50 µs. A worker not done by then is not running (another process has
//! its core): the caller blocks, and takes the next 1, 2, 4, … (at most 1024, while it goes on)
//! steps alone, so a loaded machine costs about what one thread does. Rayon boxes each spawned
//! job: `T − 1` small allocations per step (`tests/alloc_batch.rs`). A hard real-time loop steps a single [`Controller`].

use std::fmt;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use crate::controller::{check_period, Controller, ControllerState, Report, Variant};
use crate::error::{check_input, Error, InputErrorKind};
use crate::model::{Model, DOF};
use crate::params::Params;

/// An error of a batch step (or construction): the member it concerns, if one, and the error.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchError {
    /// The member whose input (or parameters) was bad, or whose step failed; `None` when the
    /// error concerns the whole batch (e.g. an input of the wrong total length).
    pub member: Option<usize>,
    /// What went wrong, as for one controller.
    pub error: Error,
}

impl fmt::Display for BatchError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.member {
            Some(i) => write!(f, "member {i}: {}", self.error),
            None => write!(f, "{}", self.error),
        }
    }
}

impl std::error::Error for BatchError {}

/// `n` controllers of one variant over one shared model, each with its own parameters.
pub struct ControllerBatch {
    members: Vec<Controller>,
    /// `None` for one thread: then the members step in the caller's thread.
    pool: Option<rayon::ThreadPool>,
    threads: usize,
    /// Each member's state and report before the step in progress (the rollback).
    saved: Vec<(ControllerState, Report)>,
    /// Each member's step error, if any, of the step in progress.
    failures: Vec<Option<Error>>,
    /// Steps still to take on the calling thread alone, after the workers kept a step waiting.
    alone_steps_left: u32,
    /// How many steps the last wait bought (doubled at each wait in a row, 0 after a step
    /// without one).
    alone_backoff: u32,
}

impl fmt::Debug for ControllerBatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ControllerBatch").field("len", &self.members.len()).field("threads", &self.threads).finish()
    }
}

/// One member's share of a batch step, as the zipped iterators hand it out: the member, its
/// failure slot, its rollback slot, its `q` and its `dq`.
type MemberStep<'a> =
    ((((&'a mut Controller, &'a mut Option<Error>), &'a mut (ControllerState, Report)), &'a [f64]), &'a [f64]);

/// How long a batch step's calling thread waits awake for the workers' last takes before it
/// blocks: several member-steps (~2.5 µs each), far more than the threads' usual difference in
/// finishing time (about one member-step), far less than a time slice (ms).
const SPIN_WAIT: std::time::Duration = std::time::Duration::from_micros(50);

/// The most steps a batch takes on the calling thread alone after its workers kept it waiting
/// (see [`ControllerBatch::step`]).
const MAX_ALONE_STEPS: u32 = 1024;

/// Counts a worker's share as done when dropped (also if its step unwinds, so the caller's
/// wait always ends).
struct Done<'a>(&'a AtomicUsize);

impl Drop for Done<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Release);
    }
}

/// Consecutive members of a batch step with their slots and inputs: a take from the queue, or all
/// of them on one thread.
type Share<'a> =
    ((((&'a mut [Controller], &'a mut [Option<Error>]), &'a mut [(ControllerState, Report)]), &'a [f64]), &'a [f64]);

/// The members a batch step has not handed out yet, taken from either end in guided takes of
/// `⌈left / 2T⌉` members. Against equal chunks (`8 T` of them, before 2026-12-21) the last take
/// is one member, so the caller waits for at most one member's step of a worker, not a chunk's;
/// and there are `O(T log n)` takes, each one lock.
struct Queue<'a> {
    members: &'a mut [Controller],
    failures: &'a mut [Option<Error>],
    saved: &'a mut [(ControllerState, Report)],
    q: &'a [f64],
    dq: &'a [f64],
    /// `2T`: a take is `⌈left / takers⌉` members.
    takers: usize,
}

impl<'a> Queue<'a> {
    /// The next take, from the front (the caller) or the back (the workers); `None` when empty.
    fn take(&mut self, front: bool) -> Option<Share<'a>> {
        let left = self.members.len();
        if left == 0 {
            return None;
        }
        let size = left.div_ceil(self.takers);
        let at = if front { size } else { left - size };
        let (members_a, members_b) = std::mem::take(&mut self.members).split_at_mut(at);
        let (failures_a, failures_b) = std::mem::take(&mut self.failures).split_at_mut(at);
        let (saved_a, saved_b) = std::mem::take(&mut self.saved).split_at_mut(at);
        let (q_a, q_b) = self.q.split_at(at * DOF);
        let (dq_a, dq_b) = self.dq.split_at(at * DOF);
        if front {
            (self.members, self.failures, self.saved, self.q, self.dq) = (members_b, failures_b, saved_b, q_b, dq_b);
            Some(((((members_a, failures_a), saved_a), q_a), dq_a))
        } else {
            (self.members, self.failures, self.saved, self.q, self.dq) = (members_a, failures_a, saved_a, q_a, dq_a);
            Some(((((members_b, failures_b), saved_b), q_b), dq_b))
        }
    }
}

/// The most members a batch may have (2²⁰: about 10 GB of controllers at ~10 kB each): more is a
/// parameter error naming `n`, before anything is allocated.
pub const MAX_MEMBERS: usize = 1 << 20;

/// The most threads a batch may be asked for: more is a parameter error naming `threads`
/// (`ControllerBatch(n=4, threads=10**4)` spent over 100 s starting 10,000 threads, issue 27
/// item 5). Below it, a batch starts no more threads than it has members.
pub const MAX_THREADS: usize = 256;

/// An empty vector with room for `per_member` `T`s for each of `n` members, or the parameter
/// error naming `n` that says the memory could not be had (an infallible allocation would abort
/// the process: issue 27 item 4, `n = 10⁶` under a 4 GB address-space limit). Also for the
/// bindings' per-member buffers.
pub fn member_buffer<T>(n: usize, per_member: usize) -> Result<Vec<T>, BatchError> {
    let mut buffer = Vec::new();
    let len = n.saturating_mul(per_member);
    buffer.try_reserve_exact(len).map_err(|e| BatchError {
        member: None,
        error: Error::parameter(
            "n",
            format!(
                "a batch of {n} members needs another {} MB, which could not be allocated ({e})",
                (len as u128 * size_of::<T>() as u128).div_ceil(1 << 20)
            ),
        ),
    })?;
    Ok(buffer)
}

/// `n` checked against [`MAX_MEMBERS`]: the error names `n`.
pub fn check_members(n: usize) -> Result<(), BatchError> {
    if n > MAX_MEMBERS {
        let reason = format!("is {n}, more than the {MAX_MEMBERS} members a batch may have (MAX_MEMBERS)");
        return Err(BatchError { member: None, error: Error::parameter("n", reason) });
    }
    Ok(())
}

/// The number of threads a batch of `n` members runs when asked for `threads` (`0`: one per
/// available core, at most [`MAX_THREADS`]): never more than `n` (a thread without a member
/// would only be woken and wait), at least 1; asked for more than [`MAX_THREADS`], an error
/// naming `threads`.
fn thread_count(threads: usize, n: usize) -> Result<usize, BatchError> {
    if threads > MAX_THREADS {
        let reason = format!("is {threads}, more than the {MAX_THREADS} a batch may run (MAX_THREADS)");
        return Err(BatchError { member: None, error: Error::parameter("threads", reason) });
    }
    let asked = if threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get()).min(MAX_THREADS)
    } else {
        threads
    };
    Ok(asked.min(n).max(1))
}

impl ControllerBatch {
    /// One member per entry of `params` (at most [`MAX_MEMBERS`]), all of `variant`, over
    /// `model`; `threads` members step at once (`0`: one per available core; at most
    /// [`MAX_THREADS`], and no more than the members). A bad parameter is an error naming its
    /// member; a batch too large for the memory, an error naming `n`.
    pub fn new(model: Arc<Model>, params: Vec<Params>, variant: Variant, threads: usize) -> Result<Self, BatchError> {
        let n = params.len();
        check_members(n)?;
        let threads = thread_count(threads, n)?;
        // Every per-member buffer is reserved before any member is built.
        let mut members = member_buffer::<Controller>(n, 1)?;
        let mut saved = member_buffer::<(ControllerState, Report)>(n, 1)?;
        let mut failures = member_buffer::<Option<Error>>(n, 1)?;
        for (i, p) in params.into_iter().enumerate() {
            let member = Controller::with_shared_model(Arc::clone(&model), p, variant)
                .map_err(|error| BatchError { member: Some(i), error })?;
            saved.push((member.state(), *member.report()));
            failures.push(None);
            members.push(member);
        }
        let pool = if threads > 1 {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads - 1) // the calling thread steps a share too
                .thread_name(|i| format!("nsb-batch-{i}"))
                .build()
                .map_err(|e| BatchError { member: None, error: Error::parameter("threads", e.to_string()) })?;
            Some(pool)
        } else {
            None
        };
        Ok(ControllerBatch { members, pool, threads, saved, failures, alone_steps_left: 0, alone_backoff: 0 })
    }

    /// The number of members.
    pub fn len(&self) -> usize {
        self.members.len()
    }

    /// Whether the batch has no member.
    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// The number of threads that step the members.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The members, in order.
    pub fn members(&self) -> &[Controller] {
        &self.members
    }

    /// Member `i`, mutably (to reset or restore it alone).
    pub fn member_mut(&mut self, i: usize) -> Option<&mut Controller> {
        self.members.get_mut(i)
    }

    /// Starts a new run of every member, member `i` at `q[7i..7i+7]`; all or nothing.
    pub fn reset(&mut self, q: &[f64]) -> Result<(), BatchError> {
        self.check_all("q", q, None)?;
        self.save();
        for (i, (member, q)) in self.members.iter_mut().zip(q.chunks_exact(DOF)).enumerate() {
            if let Err(error) = member.reset(q) {
                self.roll_back_all();
                return Err(BatchError { member: Some(i), error });
            }
        }
        Ok(())
    }

    /// One step of every member: member `i` gets `q[7i..7i+7]`, `dq[7i..7i+7]` and writes its
    /// torque into `torque[7i..7i+7]`; with `period`, each member steps as
    /// [`Controller::step_with_period`], else as [`Controller::step`]. Every input is checked
    /// before any member steps (an error names the first bad member); if a member's step fails,
    /// every member is put back as it was and `torque` is left as it was.
    pub fn step(&mut self, q: &[f64], dq: &[f64], period: Option<f64>, torque: &mut [f64]) -> Result<(), BatchError> {
        self.check_all("q", q, None)?;
        self.check_all("dq", dq, period)?;
        let expected = self.members.len() * DOF;
        if torque.len() != expected {
            let kind = InputErrorKind::WrongLength { expected, got: torque.len() };
            return Err(BatchError { member: None, error: Error::Input { argument: "torque", index: None, kind } });
        }
        // Each member saves its own rollback copy just before it steps, in the member's thread:
        // a serial pass over every member's state would be an Amdahl term of the parallel step
        // and load each member's memory twice.
        let step_one = |((((member, failure), saved), q), dq): MemberStep<'_>| {
            *saved = (member.state(), *member.report());
            let result = match period {
                Some(p) => member.step_with_period(q, dq, p),
                None => member.step(q, dq),
            };
            *failure = result.err();
        };
        let step_share = |((((members, failures), saved), q), dq): Share<'_>| {
            members
                .iter_mut()
                .zip(failures.iter_mut())
                .zip(saved.iter_mut())
                .zip(q.chunks_exact(DOF))
                .zip(dq.chunks_exact(DOF))
                .for_each(step_one)
        };
        // After a step whose workers kept the caller waiting (a worker not running: another
        // process has its core), the next steps run on the calling thread alone, 1, 2, 4, …
        // up to MAX_ALONE_STEPS while it goes on, so that a loaded machine costs about what one
        // thread does instead of a time slice a step (10–110× slower at n = 8–64 beside one busy
        // process). Scheduling only: the results are the same either way.
        let pool = self.pool.as_ref().filter(|_| self.alone_steps_left == 0);
        self.alone_steps_left = self.alone_steps_left.saturating_sub(1);
        match pool {
            None => step_share(((((&mut self.members[..], &mut self.failures[..]), &mut self.saved[..]), q), dq)),
            Some(pool) => {
                // One queue of the members, which the calling thread takes from the front and
                // the pool's `threads − 1` workers from the back until it is empty: a worker that
                // starts late or runs slower (on a VM the second vCPU's speed varies from minute
                // to minute) takes less, instead of the caller waiting idle for a fixed share;
                // and from step to step each thread tends to get the same members.
                let n = self.members.len();
                let takers = 2 * self.threads;
                let mut queue = Queue {
                    members: &mut self.members[..],
                    failures: &mut self.failures[..],
                    saved: &mut self.saved[..],
                    q,
                    dq,
                    takers,
                };
                // A worker only for members the caller would not start at once: with a batch of
                // one member no thread is woken.
                let workers = (self.threads - 1).min(n.saturating_sub(n.div_ceil(takers)));
                if workers == 0 {
                    while let Some(share) = queue.take(true) {
                        step_share(share);
                    }
                } else {
                    let queue = Mutex::new(queue);
                    // Taking cannot panic, so the lock is never poisoned; if it were, the queue
                    // itself is still consistent.
                    let take = |front| queue.lock().unwrap_or_else(PoisonError::into_inner).take(front);
                    let pending = AtomicUsize::new(workers);
                    let kept_waiting = pool.in_place_scope(|scope| {
                        for _ in 0..workers {
                            let (pending, take) = (&pending, &take);
                            scope.spawn(move |_| {
                                let _done = Done(pending);
                                while let Some(share) = take(false) {
                                    step_share(share);
                                }
                            });
                        }
                        while let Some(share) = take(true) {
                            step_share(share);
                        }
                        // Wait for the workers' last takes awake, for a while: the scope's own
                        // wait puts this thread to sleep, and on a VM waking it (and then the
                        // worker, asleep by the next step) costs tens of µs per step. A worker
                        // still pending after `SPIN_WAIT` is not running (another process has
                        // its core): then this thread blocks in the scope's wait rather than
                        // keep its own core busy, and the next steps run alone (above).
                        let spin_start = std::time::Instant::now();
                        let mut spins = 0u32;
                        while pending.load(Ordering::Acquire) != 0 {
                            std::hint::spin_loop();
                            spins = spins.wrapping_add(1);
                            if spins % 256 == 0 && spin_start.elapsed() > SPIN_WAIT {
                                return true;
                            }
                        }
                        false
                    });
                    if kept_waiting {
                        self.alone_backoff = (2 * self.alone_backoff).clamp(1, MAX_ALONE_STEPS);
                        self.alone_steps_left = self.alone_backoff;
                    } else {
                        self.alone_backoff = 0;
                    }
                }
            }
        }
        self.finish_step(torque)
    }

    /// The end of a step: a member's failure rolls every member back, else the torques are
    /// copied out.
    fn finish_step(&mut self, torque: &mut [f64]) -> Result<(), BatchError> {
        if let Some(i) = self.failures.iter().position(Option::is_some) {
            let error = self.failures[i].take().unwrap_or(Error::Numerical { quantity: "torque" });
            self.failures.iter_mut().for_each(|f| *f = None);
            self.roll_back_all();
            return Err(BatchError { member: Some(i), error });
        }
        for (member, out) in self.members.iter().zip(torque.chunks_exact_mut(DOF)) {
            out.copy_from_slice(member.report().torque.as_slice());
        }
        Ok(())
    }

    /// Checks one member-stacked input (`n × 7` values, each member's finite) and, with
    /// `period`, the period against every member's `dt`; errors name the first bad member.
    fn check_all(&self, argument: &'static str, values: &[f64], period: Option<f64>) -> Result<(), BatchError> {
        let expected = self.members.len() * DOF;
        if values.len() != expected {
            let kind = InputErrorKind::WrongLength { expected, got: values.len() };
            return Err(BatchError { member: None, error: Error::Input { argument, index: None, kind } });
        }
        for (i, (member, chunk)) in self.members.iter().zip(values.chunks_exact(DOF)).enumerate() {
            check_input(argument, chunk, DOF).map_err(|error| BatchError { member: Some(i), error })?;
            if let Some(p) = period {
                check_period(p, member.params().dt).map_err(|error| BatchError { member: Some(i), error })?;
            }
        }
        Ok(())
    }

    fn save(&mut self) {
        for (slot, member) in self.saved.iter_mut().zip(&self.members) {
            *slot = (member.state(), *member.report());
        }
    }

    fn roll_back_all(&mut self) {
        for ((state, report), member) in self.saved.iter().zip(self.members.iter_mut()) {
            member.roll_back(*state, *report);
        }
    }
}

#[cfg(all(test, feature = "urdf"))]
mod tests {
    use super::*;

    fn panda() -> Arc<Model> {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf");
        Arc::new(crate::urdf::model_from_urdf_file(path, crate::urdf::PANDA_TCP).expect("panda"))
    }

    const Q0: [f64; 7] = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];

    /// Issue 27, items 4 and 5: a thread count above [`MAX_THREADS`] is an error naming
    /// `threads` (every count from the bound to far beyond), a batch never runs more threads
    /// than members, and `n` above [`MAX_MEMBERS`], or a buffer no allocator can give, is an
    /// error naming `n` rather than an abort.
    #[test]
    fn thread_and_member_bounds() {
        let model = panda();
        for threads in [MAX_THREADS + 1, MAX_THREADS + 2, 10_000, usize::MAX] {
            let err = ControllerBatch::new(Arc::clone(&model), vec![Params::default(); 2], Variant::Bypass, threads)
                .unwrap_err();
            assert!(matches!(&err.error, Error::Parameter { name, .. } if name == "threads"), "{err}");
            assert_eq!(err.member, None);
        }
        for (n, threads, runs) in [(3, MAX_THREADS, 3), (3, 4, 3), (3, 2, 2), (1, 1, 1), (5, 0, 5)] {
            let batch =
                ControllerBatch::new(Arc::clone(&model), vec![Params::default(); n], Variant::Bypass, threads).unwrap();
            let available = std::thread::available_parallelism().map_or(1, |c| c.get());
            let expected = if threads == 0 { available.min(runs) } else { runs };
            assert_eq!(batch.threads(), expected, "n {n}, threads {threads}");
        }
        for n in [MAX_MEMBERS + 1, usize::MAX] {
            let err = check_members(n).unwrap_err();
            assert!(matches!(&err.error, Error::Parameter { name, .. } if name == "n"), "{err}");
        }
        check_members(MAX_MEMBERS).unwrap();
        // More bytes than any address space: the reservation fails, it does not abort.
        for (n, per_member) in [(usize::MAX / 8, 1), (MAX_MEMBERS, usize::MAX / 4), (usize::MAX, 2)] {
            let err = member_buffer::<Controller>(n, per_member).unwrap_err();
            assert!(matches!(&err.error, Error::Parameter { name, .. } if name == "n"), "{err}");
            assert!(err.to_string().contains("could not be allocated"), "{err}");
        }
        assert!(member_buffer::<f64>(4, DOF).unwrap().capacity() >= 4 * DOF);
    }

    /// Members with different parameters, stepped by the batch (1 to 4 threads: chunks of
    /// unequal size, fewer members than threads, 37 members in chunks of 3 or 2), against the
    /// same controllers stepped one by one: bit-identical reports.
    #[test]
    fn batch_equals_separate_controllers() {
        let model = panda();
        for (n, threads) in [(5, 1), (5, 2), (5, 3), (1, 2), (3, 4), (37, 2), (37, 3)] {
            let params: Vec<Params> = (0..n)
                .map(|i| Params {
                    beta_max: 1.2 + 0.1 * (i % 5) as f64,
                    tank_initial: 5.0 + (i % 5) as f64,
                    ..Params::default()
                })
                .collect();
            let mut batch = ControllerBatch::new(Arc::clone(&model), params.clone(), Variant::Bypass, threads).unwrap();
            let mut alone: Vec<Controller> =
                params.iter().map(|p| Controller::new((*model).clone(), p.clone(), Variant::Bypass).unwrap()).collect();
            let mut torque = vec![0.0; n * DOF];
            for k in 0..50 {
                let mut q = Vec::new();
                let mut dq = Vec::new();
                for i in 0..n {
                    for (j, q0) in Q0.iter().enumerate() {
                        q.push(q0 + 0.01 * ((k + i + j) as f64).sin());
                        dq.push(0.1 * ((k * 3 + i + 2 * j) as f64).cos());
                    }
                }
                batch.step(&q, &dq, None, &mut torque).unwrap();
                for (i, c) in alone.iter_mut().enumerate() {
                    let r = *c.step(&q[i * DOF..][..DOF], &dq[i * DOF..][..DOF]).unwrap();
                    assert_eq!(&r, batch.members()[i].report(), "member {i}, step {k}, {threads} threads");
                    assert_eq!(r.torque.as_slice(), &torque[i * DOF..][..DOF]);
                }
            }
        }
    }

    /// Every size from 1 to 40 members on 2, 3 and 4 threads (the guided takes end in single
    /// members, from either end), members with distinct tanks and inputs, against twins stepped
    /// alone with their own model copy: each member is stepped exactly once per batch step, with
    /// its own input (a take that drops, repeats or shifts a member changes its report).
    #[test]
    fn every_size_steps_each_member_once() {
        let model = panda();
        for threads in 2..=4 {
            for n in 1..=40 {
                let params: Vec<Params> =
                    (0..n).map(|i| Params { tank_initial: 1.0 + 0.25 * i as f64, ..Params::default() }).collect();
                let mut batch =
                    ControllerBatch::new(Arc::clone(&model), params.clone(), Variant::Bypass, threads).unwrap();
                let mut alone: Vec<Controller> = params
                    .iter()
                    .map(|p| Controller::new((*model).clone(), p.clone(), Variant::Bypass).unwrap())
                    .collect();
                let mut torque = vec![0.0; n * DOF];
                for k in 0..3 {
                    let q: Vec<f64> = (0..n * DOF).map(|j| Q0[j % DOF] + 0.02 * ((k * 7 + j) as f64).sin()).collect();
                    let dq: Vec<f64> = (0..n * DOF).map(|j| 0.2 * ((k * 5 + 3 * j) as f64).cos()).collect();
                    batch.step(&q, &dq, None, &mut torque).unwrap();
                    for (i, twin) in alone.iter_mut().enumerate() {
                        let r = *twin.step(&q[i * DOF..][..DOF], &dq[i * DOF..][..DOF]).unwrap();
                        assert_eq!(&r, batch.members()[i].report(), "member {i} of {n}, step {k}, {threads} threads");
                        assert_eq!(
                            r.torque.as_slice(),
                            &torque[i * DOF..][..DOF],
                            "member {i} of {n}, {threads} threads"
                        );
                    }
                }
            }
        }
    }

    /// A NaN in member 2's `dq` is an input error naming member 2, and no member steps.
    #[test]
    fn bad_member_input_changes_nothing() {
        let mut batch = ControllerBatch::new(panda(), vec![Params::default(); 4], Variant::Bypass, 2).unwrap();
        let q: Vec<f64> = (0..4).flat_map(|_| Q0).collect();
        let mut dq = vec![0.01; 4 * DOF];
        let mut torque = vec![0.0; 4 * DOF];
        batch.step(&q, &dq, None, &mut torque).unwrap();
        let before: Vec<_> = batch.members().iter().map(|c| (c.state(), *c.report())).collect();
        dq[2 * DOF + 3] = f64::NAN;
        torque.iter_mut().for_each(|t| *t = -1.0);
        let err = batch.step(&q, &dq, None, &mut torque).unwrap_err();
        assert_eq!(err.member, Some(2));
        assert!(matches!(err.error, Error::Input { argument: "dq", index: Some(3), .. }), "{err}");
        let after: Vec<_> = batch.members().iter().map(|c| (c.state(), *c.report())).collect();
        assert_eq!(before, after);
        assert!(torque.iter().all(|&t| t == -1.0));
        let err = batch.step(&q, &dq[..DOF], None, &mut torque).unwrap_err();
        assert_eq!(err.member, None);
    }
}
