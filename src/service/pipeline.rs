//! The bounded, lock-free frame pipeline between the acquisition thread and the processing
//! thread.
//!
//! Frames come from a pool made at start (`depth + 2` frames: the queue's, the one being filled
//! and the one being processed), travel through a bounded crossbeam channel and go back to the
//! pool after processing, so that steady state allocates no image memory. When processing falls
//! behind and the queue is full, the acquisition thread takes the *oldest* waiting frame out
//! of the queue, counts it as dropped and reuses its buffer: the newest frame always gets in,
//! and memory stays bounded whatever the input rate. A source that is not live (a replay as
//! fast as possible) waits for room instead, so that no recorded frame is lost. The stream
//! ends with a message that says why.

use crate::service::metrics::Metrics;
use crate::source::{Frame, FrameSource, Next, SourceError};
use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, Sender, TrySendError};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// Why a stream ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum EndReason {
    /// The source has no more frames (a replay reached its end).
    Finished,
    /// Acquisition was asked to stop.
    Stopped,
    /// The source failed and gave up.
    Failed(String),
    /// A frame was refused and the run stopped (`run --strict`): which frame and why.
    Refused(String),
}

impl std::fmt::Display for EndReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EndReason::Finished => f.write_str("finished"),
            EndReason::Stopped => f.write_str("stopped"),
            EndReason::Failed(why) => write!(f, "failed: {why}"),
            EndReason::Refused(why) => write!(f, "refused: {why}"),
        }
    }
}

/// What the processing thread receives.
#[derive(Debug)]
pub enum Message {
    /// A frame to process; give it back with [`FrameReturn::give_back`].
    Frame(Box<Frame>),
    /// The end of the stream.
    End(EndReason),
}

/// The processing side's handle for returning frames to the pool.
#[derive(Debug, Clone)]
pub struct FrameReturn(Sender<Box<Frame>>);

impl FrameReturn {
    /// Returns a processed frame's buffer to the pool.
    pub fn give_back(&self, mut frame: Box<Frame>) {
        frame.release();
        // The pool has room for every frame ever made; a closed pool means acquisition has
        // ended, and the frame is simply freed.
        let _ = self.0.try_send(frame);
    }
}

/// A running acquisition thread.
pub struct Acquisition {
    /// Frames and the end of stream, oldest first.
    pub frames: Receiver<Message>,
    /// Where processed frames go back.
    pub returns: FrameReturn,
    /// What the source reported about itself once started (a camera's model, serial,
    /// firmware and applied settings; empty when it has nothing to say).
    pub metadata: Vec<(String, String)>,
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl Acquisition {
    /// Asks the acquisition thread to stop after the frame it is acquiring.
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    /// A flag that stops acquisition when set (for signal handlers).
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.stop.clone()
    }

    /// Stops acquisition and waits for its thread.
    pub fn join(mut self) {
        self.request_stop();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Errors of starting acquisition.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The source did not start.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// The thread could not be spawned.
    #[error("acquisition thread: {0}")]
    Thread(std::io::Error),
}

/// Starts `source` on an acquisition thread feeding a queue of `depth` frames whose buffers can
/// each hold `frame_bytes` without reallocating.
pub fn start_acquisition(
    mut source: Box<dyn FrameSource>,
    depth: usize,
    frame_bytes: usize,
    metrics: Arc<Metrics>,
) -> Result<Acquisition, PipelineError> {
    let depth = depth.max(1);
    source.attach_metrics(metrics.clone());
    source.start()?;
    let frame_bytes = if source.lends_buffers() {
        0
    } else {
        frame_bytes
    };
    let metadata = source.metadata();
    let (tx, rx) = bounded::<Message>(depth);
    let pool_size = depth + 2;
    let (free_tx, free_rx) = bounded::<Box<Frame>>(pool_size);
    for _ in 0..pool_size {
        let _ = free_tx.try_send(Box::new(Frame::with_capacity(frame_bytes)));
    }
    let stop = Arc::new(AtomicBool::new(false));
    let thread_stop = stop.clone();
    let thread_rx = rx.clone();
    let thread_free = free_tx.clone();
    let handle = std::thread::Builder::new()
        .name("acquisition".into())
        .spawn(move || {
            // A panic in the source ends the stream as a failure, never as a clean end.
            let reason = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                acquire(
                    source.as_mut(),
                    &tx,
                    &thread_rx,
                    &free_rx,
                    &thread_free,
                    &thread_stop,
                    &metrics,
                )
            }))
            .unwrap_or_else(|panic| {
                EndReason::Failed(format!(
                    "the acquisition thread panicked: {}",
                    panic_message(panic.as_ref())
                ))
            });
            let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| source.stop()));
            tracing::info!(source = %source.describe(), %reason, "acquisition ended");
            // The end marker must arrive even when the queue is full: wait for room.
            let _ = tx.send_timeout(Message::End(reason), Duration::from_secs(5));
        })
        .map_err(PipelineError::Thread)?;
    Ok(Acquisition {
        frames: rx,
        returns: FrameReturn(free_tx),
        metadata,
        stop,
        handle: Some(handle),
    })
}

/// The text of a panic's payload.
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(no message)".to_owned())
}

fn acquire(
    source: &mut dyn FrameSource,
    tx: &Sender<Message>,
    rx: &Receiver<Message>,
    free_rx: &Receiver<Box<Frame>>,
    free_tx: &Sender<Box<Frame>>,
    stop: &AtomicBool,
    metrics: &Metrics,
) -> EndReason {
    let mut index = 0u64;
    let live = source.is_live();
    loop {
        if stop.load(Ordering::SeqCst) {
            return EndReason::Stopped;
        }
        // A free frame: from the pool, or the oldest waiting one when processing is behind.
        let mut frame = match free_rx.recv_timeout(Duration::from_millis(100)) {
            Ok(f) => f,
            Err(RecvTimeoutError::Timeout) => match rx.try_recv() {
                Ok(Message::Frame(mut old)) => {
                    metrics.inc_frames_dropped();
                    old.release();
                    old
                }
                Ok(Message::End(r)) => return r,
                Err(_) => continue,
            },
            Err(RecvTimeoutError::Disconnected) => return EndReason::Stopped,
        };
        match source.next(&mut frame) {
            Ok(Next::Frame) => {}
            Ok(Next::Nothing) => {
                let _ = free_tx.try_send(frame);
                continue;
            }
            Ok(Next::EndOfStream) => {
                let _ = free_tx.try_send(frame);
                return EndReason::Finished;
            }
            Err(e) => {
                let _ = free_tx.try_send(frame);
                return EndReason::Failed(e.to_string());
            }
        }
        frame.index = index;
        index += 1;
        metrics.inc_frames_in();
        let mut msg = Message::Frame(frame);
        if !live {
            // Back-pressure: wait for room, still answering a stop request.
            loop {
                match tx.send_timeout(msg, Duration::from_millis(100)) {
                    Ok(()) => break,
                    Err(crossbeam_channel::SendTimeoutError::Timeout(m)) => {
                        if stop.load(Ordering::SeqCst) {
                            return EndReason::Stopped;
                        }
                        msg = m;
                    }
                    Err(crossbeam_channel::SendTimeoutError::Disconnected(_)) => {
                        return EndReason::Stopped
                    }
                }
            }
            metrics.set_queue_depth(tx.len());
            continue;
        }
        loop {
            match tx.try_send(msg) {
                Ok(()) => break,
                Err(TrySendError::Full(m)) => {
                    // Drop the oldest waiting frame, never the newest.
                    if let Ok(Message::Frame(mut old)) = rx.try_recv() {
                        metrics.inc_frames_dropped();
                        old.release();
                        let _ = free_tx.try_send(old);
                    }
                    msg = m;
                }
                Err(TrySendError::Disconnected(_)) => return EndReason::Stopped,
            }
        }
        metrics.set_queue_depth(tx.len());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::source::{FrameSource, Next, SourceError};

    /// A source that delivers two frames and then panics.
    struct Panicking(u32);

    impl FrameSource for Panicking {
        fn describe(&self) -> String {
            "panicking source".into()
        }
        fn start(&mut self) -> Result<(), SourceError> {
            Ok(())
        }
        fn next(&mut self, frame: &mut Frame) -> Result<Next, SourceError> {
            self.0 += 1;
            assert!(self.0 <= 2, "source broke at frame {}", self.0);
            frame.fill(2, 2, crate::pixel::PixelFormat::Mono8, &[1, 2, 3, 4]);
            Ok(Next::Frame)
        }
        fn stop(&mut self) {}
        fn is_live(&self) -> bool {
            false
        }
    }

    #[test]
    fn a_panicking_source_ends_the_stream_as_a_failure() {
        let acq =
            start_acquisition(Box::new(Panicking(0)), 4, 4, Arc::new(Metrics::new())).unwrap();
        let mut frames = 0;
        let end = loop {
            match acq.frames.recv_timeout(Duration::from_secs(10)).unwrap() {
                Message::Frame(f) => {
                    frames += 1;
                    acq.returns.give_back(f);
                }
                Message::End(reason) => break reason,
            }
        };
        assert_eq!(frames, 2);
        match end {
            EndReason::Failed(why) => assert!(
                why.contains("the acquisition thread panicked: source broke at frame 3"),
                "{why}"
            ),
            other => panic!("{other:?}"),
        }
        acq.join();
    }
}
