//! [`FrameDecoder`]: turns the byte chunks a serial port delivers into messages.
//!
//! Bytes are split at every `0x00`; the bytes between two delimiters are one frame, decoded by
//! [`decode_frame`]. A corrupt frame costs only itself: the next delimiter starts afresh. Memory
//! is bounded twice: a run without a delimiter longer than any frame is dropped as it arrives,
//! and bytes pushed but not yet drained are capped at [`INPUT_CAPACITY_BYTES`].

use super::{DELIMITER, MAX_ENCODED_FRAME_BYTES, Message, ProtocolError, decode_frame};

/// The most bytes the decoder holds between [`FrameDecoder::push`] and
/// [`FrameDecoder::next_frame`]: 140 ms of 8-module telemetry at 1 kHz. A caller that drains
/// after every push never comes near it; beyond it the oldest bytes are dropped.
pub const INPUT_CAPACITY_BYTES: usize = 16 * 1024;

/// Counters of what the decoder saw, since it was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DecoderStats {
    /// Frames decoded into a message.
    pub frames_ok: u64,
    /// Frames refused (any [`ProtocolError`]), runs too long to be a frame, and input overflows.
    pub frames_corrupt: u64,
    /// Bytes discarded: those of refused frames, of over-long runs and of input overflow.
    /// Every byte pushed is thus a delimiter between frames, part of a good frame, dropped, or
    /// still buffered.
    pub bytes_dropped: u64,
}

/// A streaming frame decoder: [`push`](Self::push) bytes as they arrive, then take messages with
/// [`next_frame`](Self::next_frame) (or [`frames`](Self::frames)) until it returns `None`.
#[derive(Debug)]
pub struct FrameDecoder {
    /// Bytes pushed and not yet consumed start at `start`.
    input: Vec<u8>,
    start: usize,
    /// The run being received is longer than any frame: drop bytes until the next delimiter.
    discarding: bool,
    /// Bytes dropped by an input overflow, not yet reported.
    overflow_bytes: usize,
    stats: DecoderStats,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameDecoder {
    /// A decoder with its whole input buffer allocated up front.
    pub fn new() -> Self {
        Self {
            input: Vec::with_capacity(INPUT_CAPACITY_BYTES),
            start: 0,
            discarding: false,
            overflow_bytes: 0,
            stats: DecoderStats::default(),
        }
    }

    /// Appends received bytes. If more than [`INPUT_CAPACITY_BYTES`] would then be waiting, the
    /// oldest are dropped (and reported once by the next [`next_frame`](Self::next_frame) as
    /// [`ProtocolError::InputOverflow`]).
    pub fn push(&mut self, bytes: &[u8]) {
        if self.start > 0 {
            self.input.drain(..self.start);
            self.start = 0;
        }
        // Keep only the newest INPUT_CAPACITY_BYTES of what is waiting plus what arrives.
        let excess = (self.input.len() + bytes.len()).saturating_sub(INPUT_CAPACITY_BYTES);
        let from_input = excess.min(self.input.len());
        let from_bytes = excess - from_input;
        let cut_last = if from_bytes > 0 {
            bytes.get(from_bytes - 1)
        } else if from_input > 0 {
            self.input.get(from_input - 1)
        } else {
            None
        };
        if let Some(&last_dropped) = cut_last {
            self.input.drain(..from_input);
            self.overflow_bytes += excess;
            self.stats.bytes_dropped += excess as u64;
            // Unless the cut fell just after a delimiter, what follows it is the tail of a frame
            // whose start is gone.
            self.discarding = last_dropped != DELIMITER;
        }
        self.input
            .extend_from_slice(bytes.get(from_bytes..).unwrap_or_default());
    }

    /// The next message, or the reason the next frame was refused; `None` once every complete
    /// frame pushed so far has been taken.
    pub fn next_frame(&mut self) -> Option<Result<Message, ProtocolError>> {
        if self.overflow_bytes > 0 {
            let dropped_bytes = std::mem::take(&mut self.overflow_bytes);
            self.stats.frames_corrupt += 1;
            return Some(Err(ProtocolError::InputOverflow { dropped_bytes }));
        }
        loop {
            let waiting = self.input.get(self.start..).unwrap_or_default();
            let Some(run_len) = waiting.iter().position(|&b| b == DELIMITER) else {
                return self.hold_partial_run();
            };
            let run_start = self.start;
            self.start += run_len + 1;
            if self.discarding {
                // The tail of an over-long run (already reported) ends here.
                self.discarding = false;
                self.stats.bytes_dropped += run_len as u64;
                continue;
            }
            if run_len == 0 {
                // Two delimiters in a row: the gap between frames.
                continue;
            }
            let run = self
                .input
                .get(run_start..run_start + run_len)
                .unwrap_or_default();
            let result = decode_frame(run);
            match result {
                Ok(_) => self.stats.frames_ok += 1,
                Err(_) => {
                    self.stats.frames_corrupt += 1;
                    self.stats.bytes_dropped += run_len as u64;
                }
            }
            return Some(result);
        }
    }

    /// No delimiter is waiting: keep the partial frame, unless it is already longer than any
    /// frame, in which case drop it (reporting it once) and everything up to the next delimiter.
    fn hold_partial_run(&mut self) -> Option<Result<Message, ProtocolError>> {
        let waiting = self.input.len() - self.start;
        let report = !self.discarding && waiting > MAX_ENCODED_FRAME_BYTES;
        if self.discarding || report {
            self.stats.bytes_dropped += waiting as u64;
            self.input.clear();
            self.start = 0;
            self.discarding = true;
        }
        if report {
            self.stats.frames_corrupt += 1;
            return Some(Err(ProtocolError::FrameTooLong {
                max_bytes: MAX_ENCODED_FRAME_BYTES,
            }));
        }
        None
    }

    /// Every message (or refusal) complete so far, as an iterator over [`next_frame`](Self::next_frame).
    pub fn frames(&mut self) -> impl Iterator<Item = Result<Message, ProtocolError>> + '_ {
        std::iter::from_fn(move || self.next_frame())
    }

    /// What the decoder has seen so far.
    pub const fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Bytes pushed and not yet consumed (at most [`INPUT_CAPACITY_BYTES`], and at most
    /// [`MAX_ENCODED_FRAME_BYTES`] once drained).
    pub fn buffered_bytes(&self) -> usize {
        self.input.len() - self.start
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{HelloRequest, encode};

    fn hello_request(seq: u16) -> Vec<u8> {
        let mut out = Vec::new();
        encode(&Message::HelloRequest(HelloRequest { seq }), &mut out).expect("encodable");
        out
    }

    #[test]
    fn frames_split_byte_by_byte_are_reassembled() {
        let mut decoder = FrameDecoder::new();
        let mut got = Vec::new();
        for byte in [hello_request(1), hello_request(2)].concat() {
            decoder.push(&[byte]);
            got.extend(decoder.frames());
        }
        let seqs: Vec<_> = got.into_iter().map(|m| m.map(|m| m.seq())).collect();
        assert_eq!(seqs, [Ok(1), Ok(2)]);
        assert_eq!(
            decoder.stats(),
            DecoderStats {
                frames_ok: 2,
                frames_corrupt: 0,
                bytes_dropped: 0
            }
        );
    }

    #[test]
    fn overlong_run_is_reported_once_and_dropped() {
        let mut decoder = FrameDecoder::new();
        let garbage = vec![0x55; MAX_ENCODED_FRAME_BYTES + 10];
        decoder.push(&garbage);
        assert!(matches!(
            decoder.next_frame(),
            Some(Err(ProtocolError::FrameTooLong { .. }))
        ));
        assert_eq!(decoder.buffered_bytes(), 0);
        decoder.push(&[0x55; 5]);
        decoder.push(&hello_request(9));
        let seqs: Vec<_> = decoder.frames().map(|m| m.map(|m| m.seq())).collect();
        assert_eq!(seqs, [Ok(9)]);
        // The garbage (268 + 5 bytes) is dropped; the frame's own leading delimiter ends it.
        let stats = decoder.stats();
        assert_eq!((stats.frames_ok, stats.frames_corrupt), (1, 1));
        assert_eq!(stats.bytes_dropped, garbage.len() as u64 + 5);
    }

    #[test]
    fn input_overflow_keeps_the_newest_bytes() {
        let mut decoder = FrameDecoder::new();
        let frame = hello_request(3);
        let mut flood = vec![0x11; INPUT_CAPACITY_BYTES];
        flood.extend_from_slice(&frame);
        decoder.push(&flood);
        assert_eq!(decoder.buffered_bytes(), INPUT_CAPACITY_BYTES);
        assert_eq!(
            decoder.next_frame(),
            Some(Err(ProtocolError::InputOverflow {
                dropped_bytes: frame.len()
            }))
        );
        // The garbage left in front of the frame is the tail of what the overflow cut: dropped
        // without a second report, so every garbage byte is counted once.
        let rest: Vec<_> = decoder.frames().map(|m| m.map(|m| m.seq())).collect();
        assert_eq!(rest, [Ok(3)]);
        assert_eq!(decoder.stats().bytes_dropped, INPUT_CAPACITY_BYTES as u64);
        assert_eq!(decoder.buffered_bytes(), 0);
    }
}
