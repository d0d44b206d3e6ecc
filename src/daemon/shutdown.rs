//! One cancellation token through every wait of the daemon (as mini-redis' `Shutdown`): the
//! process installs its signal handlers first and triggers the token on the first signal; every
//! step of a run selects on it.

use std::future::Future;
use tokio::sync::watch;

/// The sending half: triggers the shutdown once (later calls are no-ops).
#[derive(Debug, Clone)]
pub struct ShutdownTrigger {
    tx: watch::Sender<bool>,
}

/// The receiving half, cloned into every task that must stop.
#[derive(Debug, Clone)]
pub struct Shutdown {
    rx: watch::Receiver<bool>,
}

/// A new untriggered token.
pub fn channel() -> (ShutdownTrigger, Shutdown) {
    let (tx, rx) = watch::channel(false);
    (ShutdownTrigger { tx }, Shutdown { rx })
}

impl ShutdownTrigger {
    /// Asks every task of the run to stop.
    pub fn trigger(&self) {
        self.tx.send_replace(true);
    }
}

impl Shutdown {
    /// A token that never triggers (library callers without signals).
    pub fn never() -> Shutdown {
        let (t, s) = channel();
        std::mem::forget(t);
        s
    }

    pub(crate) fn is_triggered(&self) -> bool {
        *self.rx.borrow()
    }

    /// Resolves once the shutdown is triggered (never, if the trigger is dropped untriggered).
    pub async fn wait(&mut self) {
        if self.rx.wait_for(|v| *v).await.is_err() {
            std::future::pending::<()>().await;
        }
    }

    /// Runs `fut` unless the shutdown comes first (then `None`; `fut` is dropped).
    pub(crate) async fn or_cancel<T>(&mut self, fut: impl Future<Output = T>) -> Option<T> {
        if self.is_triggered() {
            return None;
        }
        tokio::select! {
            biased;
            _ = self.wait() => None,
            r = fut => Some(r),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[tokio::test]
    async fn a_trigger_cancels_a_pending_wait_and_every_later_one() {
        let (t, mut s) = channel();
        let mut s2 = s.clone();
        assert!(!s.is_triggered());
        let quick = s.or_cancel(async { 7 }).await;
        assert_eq!(quick, Some(7));
        let waiter = tokio::spawn(async move {
            s2.or_cancel(tokio::time::sleep(Duration::from_secs(30)))
                .await
        });
        tokio::time::sleep(Duration::from_millis(20)).await;
        t.trigger();
        let r = tokio::time::timeout(Duration::from_secs(2), waiter)
            .await
            .expect("cancelled within 2 s")
            .unwrap();
        assert_eq!(r, None);
        assert!(s.is_triggered());
        assert_eq!(s.or_cancel(async { 1 }).await, None);
    }

    #[tokio::test]
    async fn never_does_not_cancel() {
        let mut s = Shutdown::never();
        assert_eq!(s.or_cancel(async { 3 }).await, Some(3));
    }
}
