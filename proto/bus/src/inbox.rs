//! Non-blocking hand-offs from Zenoh to async tasks: an [`Inbox`] keeps the newest samples of
//! a subscriber and drops (and counts) the oldest when its reader falls behind.
//!
//! Zenoh delivers a sample by calling the subscriber's handler on the thread that put it (for
//! a publisher in the same session: the publisher's own task) or on a transport thread. Its
//! default handler is a bounded FIFO whose `send` *blocks* when full, so a reader that falls
//! behind stalls whoever publishes: with the server's teleop handler putting commands and the
//! agent's link putting states on the same runtime, both workers once parked in such sends and
//! the whole server locked up. An inbox never blocks its sender: it is a
//! [`tokio::sync::broadcast`] channel with one reader, whose lag is the count of samples lost.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use tokio::sync::broadcast;
use zenoh::handlers::Callback;

/// The reading end of a subscriber's hand-off (see the module docs).
#[derive(Debug)]
pub struct Inbox<T> {
    rx: broadcast::Receiver<T>,
    dropped: Arc<AtomicU64>,
}

/// A Zenoh handler (`.with(...)` on a subscriber or queryable builder) holding at most
/// `capacity` items: the callback never blocks, and the [`Inbox`] reads them in order.
pub fn drop_oldest<T: Clone + Send + 'static>(capacity: usize) -> (Callback<T>, Inbox<T>) {
    let (tx, rx) = broadcast::channel(capacity.max(1));
    let callback = Callback::from(move |item: T| {
        // No reader left means the task is gone: nothing to deliver to.
        let _ = tx.send(item);
    });
    let inbox = Inbox {
        rx,
        dropped: Arc::new(AtomicU64::new(0)),
    };
    (callback, inbox)
}

impl<T: Clone> Inbox<T> {
    /// The oldest item still held; `None` once the subscriber is gone (its callback dropped)
    /// and everything is read. Items lost to a full inbox are counted in [`Inbox::dropped`].
    pub async fn recv(&mut self) -> Option<T> {
        loop {
            match self.rx.recv().await {
                Ok(item) => return Some(item),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    self.dropped.fetch_add(n, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    }

    /// [`Self::recv`], but the items lost since the last call are told as `Err(n)` before the
    /// next item (which then follows at once): for a reader that must act on a loss (an e-stop
    /// inbox, which fails safe).
    pub async fn recv_or_lost(&mut self) -> Option<Result<T, u64>> {
        match self.rx.recv().await {
            Ok(item) => Some(Ok(item)),
            Err(broadcast::error::RecvError::Lagged(n)) => {
                self.dropped.fetch_add(n, Ordering::Relaxed);
                Some(Err(n))
            }
            Err(broadcast::error::RecvError::Closed) => None,
        }
    }

    /// How many items were dropped because the reader fell behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// A counter shared with this inbox, to report its drops elsewhere.
    pub fn dropped_counter(&self) -> Arc<AtomicU64> {
        self.dropped.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_loss_is_told_before_the_items_that_remain() {
        let (callback, mut inbox) = drop_oldest::<u32>(4);
        for n in 0..10 {
            callback.call(n);
        }
        drop(callback);
        let mut got = Vec::new();
        while let Some(next) = inbox.recv_or_lost().await {
            got.push(next);
        }
        assert_eq!(got, [Err(6), Ok(6), Ok(7), Ok(8), Ok(9)]);
        assert_eq!(inbox.dropped(), 6);
    }

    #[tokio::test]
    async fn a_full_inbox_drops_the_oldest_and_never_blocks_the_sender() {
        let (callback, mut inbox) = drop_oldest::<u32>(4);
        // Far more than it holds, from this very task: a blocking send would hang here.
        for n in 0..1000 {
            callback.call(n);
        }
        let mut got = Vec::new();
        drop(callback);
        while let Some(n) = inbox.recv().await {
            got.push(n);
        }
        assert_eq!(got, [996, 997, 998, 999]);
        assert_eq!(inbox.dropped(), 996);
    }
}
