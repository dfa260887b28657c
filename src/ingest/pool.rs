//! One bag on several cores (issue 13 item 2): the calling thread reads items and hands each to
//! a small pool of workers, and takes the results back in the order the items were read, so
//! what comes out is exactly what one thread doing both would give (same results, same first
//! error, same order of the caller's side effects).
//!
//! Memory stays bounded: at most [`IN_FLIGHT_PER_WORKER`] items per worker are read and not yet
//! taken (the job channel is bounded, and results waiting for an earlier one are counted too).
//! A panic in a worker is caught there and resumed on the calling thread when its result's
//! turn comes, so the caller's `catch_unwind` (one bag's, in the batch) sees it as if the
//! work had run there.

use std::collections::BTreeMap;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::Mutex;
use std::sync::mpsc::{channel, sync_channel};

/// Items read ahead per worker: one being worked on, one waiting, so a worker never idles
/// while the reader fetches the next message.
pub(crate) const IN_FLIGHT_PER_WORKER: usize = 2;

/// Runs `work` on every item of `items` on `workers` threads (on the calling thread alone when
/// `workers` <= 1) and hands the results to `take` in the order of `items`; the first error of
/// `take` stops reading and is returned.
pub(crate) fn map_in_order<T: Send, R: Send, E>(
    workers: usize,
    items: impl Iterator<Item = T>,
    work: impl Fn(T) -> R + Sync,
    mut take: impl FnMut(R) -> Result<(), E>,
) -> Result<(), E> {
    if workers <= 1 {
        for item in items {
            take(work(item))?;
        }
        return Ok(());
    }
    let limit = IN_FLIGHT_PER_WORKER * workers;
    let (job_tx, job_rx) = sync_channel::<(usize, T)>(limit);
    let job_rx = Mutex::new(job_rx);
    let (result_tx, result_rx) = channel::<(usize, std::thread::Result<R>)>();
    let (job_rx, work) = (&job_rx, &work);
    std::thread::scope(move |scope| {
        for _ in 0..workers {
            let result_tx = result_tx.clone();
            scope.spawn(move || {
                loop {
                    // The lock is held only while waiting for the next job.
                    let next = match job_rx.lock() {
                        Ok(rx) => rx.recv(),
                        Err(_) => break,
                    };
                    let Ok((seq, item)) = next else { break };
                    let result = catch_unwind(AssertUnwindSafe(|| work(item)));
                    if result_tx.send((seq, result)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(result_tx);
        // Returning (an error of `take`, or the end) drops `job_tx` and `result_rx`: the
        // workers finish the item in hand and stop, and the scope joins them.
        let mut items = items.fuse();
        let (mut sent, mut next) = (0usize, 0usize);
        let mut arrived: BTreeMap<usize, std::thread::Result<R>> = BTreeMap::new();
        loop {
            while sent - next < limit {
                let Some(item) = items.next() else { break };
                if job_tx.send((sent, item)).is_err() {
                    break;
                }
                sent += 1;
            }
            if next == sent {
                return Ok(());
            }
            let result = loop {
                if let Some(r) = arrived.remove(&next) {
                    break r;
                }
                match result_rx.recv() {
                    Ok((seq, r)) => {
                        arrived.insert(seq, r);
                    }
                    // Every worker catches its panics and stops only once the channels close,
                    // so this is unreachable; it is a panic (the bag's, caught) if not.
                    Err(_) => panic!("the frame workers stopped before item {next} was done"),
                }
            };
            next += 1;
            match result {
                Ok(r) => take(r)?,
                Err(payload) => resume_unwind(payload),
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Results come back in item order whatever order the workers finish in, and the first
    /// error of `take` is returned (items after it are not all taken).
    #[test]
    fn results_come_in_item_order_and_stop_at_the_first_error() {
        for workers in [1, 2, 3, 5] {
            let mut got = Vec::new();
            let r: Result<(), String> = map_in_order(
                workers,
                0..200u64,
                |i| {
                    // Later items finish first often: work shrinks with the index.
                    std::thread::sleep(std::time::Duration::from_micros((200 - i) % 7 * 50));
                    i * i
                },
                |v| {
                    got.push(v);
                    Ok(())
                },
            );
            assert_eq!(r, Ok(()));
            assert_eq!(got, (0..200u64).map(|i| i * i).collect::<Vec<_>>());
            let mut taken = Vec::new();
            let r = map_in_order(
                workers,
                0..200u64,
                |i| i,
                |v| {
                    taken.push(v);
                    if v == 37 || v == 90 {
                        Err(format!("item {v}"))
                    } else {
                        Ok(())
                    }
                },
            );
            assert_eq!(r, Err("item 37".to_string()), "{workers} workers");
            assert_eq!(taken, (0..=37).collect::<Vec<_>>());
        }
    }

    /// A panic in a worker reaches the caller with its own message once the results before it
    /// are taken, and nothing waits forever.
    #[test]
    fn a_worker_panic_is_resumed_on_the_calling_thread() {
        for workers in [1, 3] {
            let mut taken = Vec::new();
            let caught = catch_unwind(AssertUnwindSafe(|| {
                map_in_order(
                    workers,
                    0..100u32,
                    |i| {
                        if i == 41 {
                            panic!("frame {i} exploded");
                        }
                        i
                    },
                    |v| {
                        taken.push(v);
                        Ok::<(), ()>(())
                    },
                )
            }))
            .unwrap_err();
            let text = caught.downcast_ref::<String>().cloned().unwrap_or_default();
            assert_eq!(text, "frame 41 exploded", "{workers} workers");
            assert_eq!(taken, (0..41).collect::<Vec<_>>());
        }
    }
}
