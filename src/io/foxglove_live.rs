//! The live view: the dive log's topics served to the Foxglove app over WebSocket with the Foxglove SDK's server,
//! on its own thread and runtime, so that it never slows the navigation loop. Each client is a sink of its own
//! with a bounded queue: a slow or stuck client loses its oldest messages, and the loop's `log` calls never wait.
//! Meant for the vehicle's tether network: it binds only the address it is given, without TLS or authentication.

use std::net::SocketAddr;
use std::sync::{mpsc, Arc, Mutex};
use std::time::Duration;

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context, SinkId};
use thiserror::Error;

/// Messages queued per client before the oldest are dropped.
const CLIENT_BACKLOG: usize = 1024;

/// The live view cannot start.
#[derive(Debug, Error)]
pub enum LiveError {
    /// Not `HOST:PORT`.
    #[error("--foxglove {0}: expected HOST:PORT, e.g. 192.168.2.2:8765 (the tether) or 127.0.0.1:8765")]
    Address(String),
    /// The server did not start (the port is taken, the address is not this machine's).
    #[error("foxglove server on {addr}: {why}")]
    Start {
        /// Where.
        addr: String,
        /// Why.
        why: String,
    },
}

/// New subscriptions, answered by the dive log with a snapshot of the accumulated scenes.
#[derive(Default)]
struct Subscriptions(Mutex<Vec<(SinkId, String)>>);

impl ServerListener for Subscriptions {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        if let Some(sink) = client.sink_id() {
            self.0.lock().unwrap_or_else(|p| p.into_inner()).push((sink, channel.topic().to_string()));
        }
    }
}

/// A running live view.
pub struct LiveView {
    addr: SocketAddr,
    subscriptions: Arc<Subscriptions>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    stopped: mpsc::Receiver<()>,
}

/// `HOST:PORT` (`[::1]:PORT` for IPv6) into its parts.
fn split(addr: &str) -> Option<(String, u16)> {
    let (host, port) = addr.rsplit_once(':')?;
    let host = host.strip_prefix('[').and_then(|h| h.strip_suffix(']')).unwrap_or(host);
    if host.is_empty() {
        return None;
    }
    Some((host.to_string(), port.parse().ok()?))
}

impl LiveView {
    /// Serves the channels of `context` on `addr` (`HOST:PORT`; port 0 picks a free one).
    pub fn start(context: &Arc<Context>, addr: &str) -> Result<Self, LiveError> {
        let (host, port) = split(addr).ok_or_else(|| LiveError::Address(addr.to_string()))?;
        let start_error = |why: String| LiveError::Start { addr: addr.to_string(), why };
        let subscriptions = Arc::new(Subscriptions::default());
        let listener: Arc<dyn ServerListener> = subscriptions.clone();
        let server = context
            .websocket_server()
            .name(concat!("hippo3d ", env!("CARGO_PKG_VERSION")))
            .bind(host.clone(), port)
            .message_backlog_size(CLIENT_BACKLOG)
            .listener(listener);
        let (started_tx, started_rx) = mpsc::channel::<Result<u16, String>>();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let (stopped_tx, stopped_rx) = mpsc::channel::<()>();
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .thread_name("foxglove")
            .build()
            .map_err(|e| start_error(e.to_string()))?;
        std::thread::Builder::new()
            .name("foxglove".into())
            .spawn(move || {
                runtime.block_on(async move {
                    let handle = match server.start().await {
                        Ok(handle) => handle,
                        Err(e) => {
                            let _ = started_tx.send(Err(e.to_string()));
                            return;
                        }
                    };
                    let _ = started_tx.send(Ok(handle.port()));
                    // Serve until stopped (or the owner is gone).
                    let _ = stop_rx.await;
                    let shutdown = handle.stop();
                    let _ = tokio::time::timeout(Duration::from_secs(1), shutdown.wait()).await;
                });
                let _ = stopped_tx.send(());
            })
            .map_err(|e| start_error(e.to_string()))?;
        let port = match started_rx.recv() {
            Ok(Ok(port)) => port,
            Ok(Err(why)) => return Err(start_error(why)),
            Err(_) => return Err(start_error("the server thread ended".to_string())),
        };
        let ip = host
            .parse()
            .or_else(|_| {
                std::net::ToSocketAddrs::to_socket_addrs(&(host.as_str(), port))
                    .ok()
                    .and_then(|mut a| a.next())
                    .map(|a| a.ip())
                    .ok_or(())
            })
            .map_err(|_| start_error(format!("cannot resolve {host}")))?;
        Ok(Self { addr: SocketAddr::new(ip, port), subscriptions, stop: Some(stop_tx), stopped: stopped_rx })
    }

    /// The address served on (with the port chosen when 0 was asked).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The subscriptions made since the last call: which client (as a sink) subscribed to which topic.
    pub fn new_subscriptions(&self) -> Vec<(SinkId, String)> {
        std::mem::take(&mut *self.subscriptions.0.lock().unwrap_or_else(|p| p.into_inner()))
    }

    /// Closes the connections and stops the server (waiting a second at most).
    pub fn stop(mut self) {
        self.shut_down();
    }

    fn shut_down(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
            let _ = self.stopped.recv_timeout(Duration::from_secs(2));
        }
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        self.shut_down();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_split_into_host_and_port() {
        assert_eq!(split("127.0.0.1:8765"), Some(("127.0.0.1".to_string(), 8765)));
        assert_eq!(split("[::1]:0"), Some(("::1".to_string(), 0)));
        assert_eq!(split("tether:8765"), Some(("tether".to_string(), 8765)));
        assert_eq!(split("8765"), None);
        assert_eq!(split(":8765"), None);
        assert_eq!(split("host:99999"), None);
    }

    #[test]
    fn a_server_on_port_zero_reports_its_port_and_stops() {
        let context = Context::new();
        let live = LiveView::start(&context, "127.0.0.1:0").unwrap();
        assert_ne!(live.addr().port(), 0);
        assert!(std::net::TcpStream::connect(live.addr()).is_ok());
        let taken = LiveView::start(&context, &live.addr().to_string());
        assert!(matches!(taken, Err(LiveError::Start { .. })), "the port is taken");
        live.stop();
    }
}
