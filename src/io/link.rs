//! The MAVLink link at the edge: UDP, TCP and serial transports moving raw bytes, with reconnection.
//!
//! A link runs as its own task. It hands received bytes, stamped on the caller's clock at arrival, to a bounded
//! channel, and sends the frames it is given. UDP never reports a lost peer (loss is noticed by heartbeat age);
//! TCP reconnects with back-off; a serial port is reopened with back-off. Sending never blocks the caller: a frame
//! that finds the send queue full is dropped and counted.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use thiserror::Error;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::mpsc;

/// A link address as rust-mavlink writes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkAddr {
    /// `udpin:HOST:PORT`: bind here; answer the autopilot at the address its HEARTBEAT came from (set by the caller
    /// with [`Link::set_peer`]), or whoever sent last until then.
    UdpIn(String),
    /// `udpout:HOST:PORT`: send here from an ephemeral port.
    UdpOut(String),
    /// `tcpin:HOST:PORT`: listen, one client at a time.
    TcpIn(String),
    /// `tcpout:HOST:PORT`: connect (and reconnect).
    TcpOut(String),
    /// `serial:PATH:BAUD`.
    Serial {
        /// Device path, e.g. `/dev/ttyACM0`.
        path: String,
        /// Baud rate.
        baud: u32,
    },
}

/// A link that cannot be opened or an address that cannot be parsed.
#[derive(Debug, Error)]
pub enum LinkError {
    /// The address is malformed.
    #[error("link `{0}`: {1}")]
    Address(String, &'static str),
    /// The socket or port cannot be opened.
    #[error("link {0}: {1}")]
    Open(String, std::io::Error),
}

impl LinkAddr {
    /// Parses `udpin:`, `udpout:`, `tcpin:`, `tcpout:` (`HOST:PORT`) or `serial:PATH:BAUD`.
    pub fn parse(text: &str) -> Result<Self, LinkError> {
        let bad = |why| LinkError::Address(text.to_string(), why);
        let (kind, rest) = text.split_once(':').ok_or_else(|| bad("expected KIND:ADDRESS"))?;
        if kind == "serial" {
            let (path, baud) = rest.rsplit_once(':').ok_or_else(|| bad("expected serial:PATH:BAUD"))?;
            let baud =
                baud.parse::<u32>().ok().filter(|b| *b > 0).ok_or_else(|| bad("the baud rate is not a number"))?;
            if path.is_empty() {
                return Err(bad("expected serial:PATH:BAUD"));
            }
            return Ok(Self::Serial { path: path.to_string(), baud });
        }
        let port_ok = rest.rsplit_once(':').is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
        if !port_ok {
            return Err(bad("expected KIND:HOST:PORT with a numeric port"));
        }
        let rest = rest.to_string();
        Ok(match kind {
            "udpin" => Self::UdpIn(rest),
            "udpout" | "udp" => Self::UdpOut(rest),
            "tcpin" => Self::TcpIn(rest),
            "tcpout" | "tcp" => Self::TcpOut(rest),
            _ => return Err(bad("unknown kind (udpin, udpout, tcpin, tcpout, serial)")),
        })
    }
}

impl std::fmt::Display for LinkAddr {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::UdpIn(a) => write!(f, "udpin:{a}"),
            Self::UdpOut(a) => write!(f, "udpout:{a}"),
            Self::TcpIn(a) => write!(f, "tcpin:{a}"),
            Self::TcpOut(a) => write!(f, "tcpout:{a}"),
            Self::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
        }
    }
}

/// What a link reports.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkEvent {
    /// Bytes received, with the datagram's source on a UDP link.
    Bytes {
        /// The bytes.
        bytes: Vec<u8>,
        /// Where a datagram came from (`udpin`, `udpout`); `None` on a stream.
        from: Option<SocketAddr>,
    },
    /// A connection came up (TCP, serial), with a description.
    Up(String),
    /// A connection went down, with the reason.
    Down(String),
}

/// One clock for every input: UNIX µs at start plus monotonic time since (never goes backwards).
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    start: Instant,
    start_unix_us: u64,
}

impl Clock {
    /// A clock starting now.
    pub fn new() -> Self {
        let unix = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        Self { start: Instant::now(), start_unix_us: unix.as_micros() as u64 }
    }

    /// Now, µs.
    pub fn now_us(&self) -> u64 {
        self.start_unix_us + self.start.elapsed().as_micros() as u64
    }
}

impl Default for Clock {
    fn default() -> Self {
        Self::new()
    }
}

/// An open link: stamped events in, frames out.
pub struct Link {
    /// Received bytes and connection changes, stamped (µs on the clock) at arrival.
    pub events: mpsc::Receiver<(u64, LinkEvent)>,
    tx: mpsc::Sender<Vec<u8>>,
    /// The local address of a socket link (useful with port 0).
    pub local_addr: Option<SocketAddr>,
    dropped: Arc<AtomicUsize>,
    peer: Arc<std::sync::Mutex<Option<SocketAddr>>>,
}

const EVENT_QUEUE: usize = 1024;
const SEND_QUEUE: usize = 256;

impl Link {
    /// Opens `addr`; the link's task runs until the `Link` is dropped.
    pub async fn open(addr: &LinkAddr, clock: Clock) -> Result<Self, LinkError> {
        let (events_tx, events) = mpsc::channel(EVENT_QUEUE);
        let (tx, frames) = mpsc::channel::<Vec<u8>>(SEND_QUEUE);
        let name = addr.to_string();
        let open_err = |e| LinkError::Open(name.clone(), e);
        let peer = Arc::new(std::sync::Mutex::new(None));
        let local_addr = match addr {
            LinkAddr::UdpIn(a) => {
                let socket = UdpSocket::bind(a.as_str()).await.map_err(open_err)?;
                let local = socket.local_addr().ok();
                tokio::spawn(udp_task(socket, None, peer.clone(), frames, events_tx, clock));
                local
            }
            LinkAddr::UdpOut(a) => {
                let target = tokio::net::lookup_host(a.as_str())
                    .await
                    .map_err(open_err)?
                    .next()
                    .ok_or_else(|| open_err(std::io::Error::other("no address")))?;
                let bind = if target.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" };
                let socket = UdpSocket::bind(bind).await.map_err(open_err)?;
                let local = socket.local_addr().ok();
                tokio::spawn(udp_task(socket, Some(target), peer.clone(), frames, events_tx, clock));
                local
            }
            LinkAddr::TcpIn(a) => {
                let listener = TcpListener::bind(a.as_str()).await.map_err(open_err)?;
                let local = listener.local_addr().ok();
                tokio::spawn(tcp_in_task(listener, frames, events_tx, clock));
                local
            }
            LinkAddr::TcpOut(a) => {
                tokio::spawn(tcp_out_task(a.clone(), frames, events_tx, clock));
                None
            }
            LinkAddr::Serial { path, baud } => {
                // Fail early on a port that does not exist; later failures are retried.
                serialport::new(path, *baud).open().map_err(|e| open_err(std::io::Error::other(e.to_string())))?;
                let (path, baud) = (path.clone(), *baud);
                std::thread::spawn(move || serial_thread(path, baud, frames, events_tx, clock));
                None
            }
        };
        Ok(Self { events, tx, local_addr, dropped: Arc::new(AtomicUsize::new(0)), peer })
    }

    /// `udpin`: from now on, send to `peer` only (the autopilot's address, learned from its HEARTBEAT), not to
    /// whoever sent last: on a link with several senders (a GCS, a router's other endpoints, a spoofer) the
    /// estimates must reach the vehicle. No effect on other links.
    pub fn set_peer(&self, peer: SocketAddr) {
        *self.peer.lock().unwrap_or_else(|p| p.into_inner()) = Some(peer);
    }

    /// The address set with [`Link::set_peer`].
    pub fn peer(&self) -> Option<SocketAddr> {
        *self.peer.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Queues one frame; drops it (counted) when the queue is full or the link has ended.
    pub fn send(&self, frame: Vec<u8>) {
        if self.tx.try_send(frame).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Queues one frame, waiting for room (for callers outside the async runtime, such as `replay --send`).
    pub fn send_blocking(&self, frame: Vec<u8>) {
        if self.tx.blocking_send(frame).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Frames dropped on a full send queue.
    pub fn dropped(&self) -> usize {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Waits (bounded) until every queued frame has been handed to the transport.
    pub async fn flush(&self, timeout: Duration) {
        let deadline = tokio::time::Instant::now() + timeout;
        while self.tx.capacity() < SEND_QUEUE && tokio::time::Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }
}

/// Events dropped on a full receive queue (the main loop fell behind), over all links of the process.
static RECEIVE_DROPS: AtomicUsize = AtomicUsize::new(0);

/// Received events dropped because the main loop fell behind (a full queue).
pub fn receive_drops() -> usize {
    RECEIVE_DROPS.load(Ordering::Relaxed)
}

/// Hands an event on; a full queue drops it, counted (the reader must never stall the transport).
fn deliver(events: &mpsc::Sender<(u64, LinkEvent)>, clock: &Clock, event: LinkEvent) -> bool {
    match events.try_send((clock.now_us(), event)) {
        Ok(()) => true,
        Err(mpsc::error::TrySendError::Full(_)) => {
            RECEIVE_DROPS.fetch_add(1, Ordering::Relaxed);
            true
        }
        Err(mpsc::error::TrySendError::Closed(_)) => false,
    }
}

async fn udp_task(
    socket: UdpSocket,
    mut peer: Option<SocketAddr>,
    pinned: Arc<std::sync::Mutex<Option<SocketAddr>>>,
    mut frames: mpsc::Receiver<Vec<u8>>,
    events: mpsc::Sender<(u64, LinkEvent)>,
    clock: Clock,
) {
    let fixed = peer.is_some();
    let mut buf = vec![0u8; 65_536];
    loop {
        tokio::select! {
            received = socket.recv_from(&mut buf) => match received {
                Ok((n, from)) => {
                    if !fixed {
                        peer = Some(from); // udpin: whoever sent last, until the autopilot is pinned
                    }
                    if !deliver(&events, &clock, LinkEvent::Bytes { bytes: buf[..n].to_vec(), from: Some(from) }) {
                        return;
                    }
                }
                Err(e) => tracing::debug!("udp receive: {e}"), // e.g. ICMP port unreachable: keep going
            },
            frame = frames.recv() => match frame {
                Some(frame) => {
                    let pinned = if fixed { None } else { *pinned.lock().unwrap_or_else(|p| p.into_inner()) };
                    if let Some(peer) = pinned.or(peer) {
                        if let Err(e) = socket.send_to(&frame, peer).await {
                            tracing::debug!("udp send to {peer}: {e}");
                        }
                    } // udpin with no peer yet: nobody to send to
                }
                None => return,
            },
        }
    }
}

/// Serves one TCP connection until it fails; `false` when the link is being closed.
async fn serve_stream(
    stream: TcpStream,
    frames: &mut mpsc::Receiver<Vec<u8>>,
    events: &mpsc::Sender<(u64, LinkEvent)>,
    clock: &Clock,
) -> bool {
    let _ = stream.set_nodelay(true);
    let peer = stream.peer_addr().map(|a| a.to_string()).unwrap_or_default();
    if !deliver(events, clock, LinkEvent::Up(format!("tcp {peer}"))) {
        return false;
    }
    let (mut reader, mut writer) = stream.into_split();
    let mut buf = vec![0u8; 16_384];
    let reason = loop {
        tokio::select! {
            read = reader.read(&mut buf) => match read {
                Ok(0) => break "closed by peer".to_string(),
                Ok(n) => {
                    if !deliver(events, clock, LinkEvent::Bytes { bytes: buf[..n].to_vec(), from: None }) {
                        return false;
                    }
                }
                Err(e) => break e.to_string(),
            },
            frame = frames.recv() => match frame {
                Some(frame) => {
                    if let Err(e) = writer.write_all(&frame).await {
                        break e.to_string();
                    }
                }
                None => return false,
            },
        }
    };
    deliver(events, clock, LinkEvent::Down(format!("tcp {peer}: {reason}")))
}

/// Discards frames queued while there is no connection (they would be stale), until `deadline`.
async fn discard_until(frames: &mut mpsc::Receiver<Vec<u8>>, deadline: tokio::time::Instant) -> bool {
    loop {
        tokio::select! {
            frame = frames.recv() => if frame.is_none() { return false },
            _ = tokio::time::sleep_until(deadline) => return true,
        }
    }
}

async fn tcp_out_task(
    addr: String,
    mut frames: mpsc::Receiver<Vec<u8>>,
    events: mpsc::Sender<(u64, LinkEvent)>,
    clock: Clock,
) {
    let mut backoff = Duration::from_millis(250);
    loop {
        match TcpStream::connect(addr.as_str()).await {
            Ok(stream) => {
                backoff = Duration::from_millis(250);
                if !serve_stream(stream, &mut frames, &events, &clock).await {
                    return;
                }
            }
            Err(e) => tracing::debug!("tcp connect {addr}: {e}"),
        }
        if !discard_until(&mut frames, tokio::time::Instant::now() + backoff).await {
            return;
        }
        backoff = (backoff * 2).min(Duration::from_secs(5));
    }
}

async fn tcp_in_task(
    listener: TcpListener,
    mut frames: mpsc::Receiver<Vec<u8>>,
    events: mpsc::Sender<(u64, LinkEvent)>,
    clock: Clock,
) {
    loop {
        let accepted = tokio::select! {
            accepted = listener.accept() => accepted,
            frame = frames.recv() => if frame.is_none() { return } else { continue },
        };
        match accepted {
            Ok((stream, _)) => {
                if !serve_stream(stream, &mut frames, &events, &clock).await {
                    return;
                }
            }
            Err(e) => {
                tracing::debug!("tcp accept: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

/// The serial port on threads of its own (serialport is blocking): reads hand bytes on, a writer drains frames;
/// a failed port is reopened with back-off.
fn serial_thread(
    path: String,
    baud: u32,
    mut frames: mpsc::Receiver<Vec<u8>>,
    events: mpsc::Sender<(u64, LinkEvent)>,
    clock: Clock,
) {
    let mut backoff = Duration::from_millis(250);
    loop {
        if events.is_closed() {
            return;
        }
        let port = match serialport::new(&path, baud).timeout(Duration::from_millis(100)).open() {
            Ok(p) => p,
            Err(e) => {
                tracing::debug!("serial {path}: {e}");
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(Duration::from_secs(5));
                while frames.try_recv().is_ok() {}
                continue;
            }
        };
        backoff = Duration::from_millis(250);
        let Ok(mut writer) = port.try_clone() else { continue };
        let mut reader = port;
        deliver(&events, &clock, LinkEvent::Up(format!("serial {path} at {baud}")));
        let failed = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let failed_r = failed.clone();
        let events_r = events.clone();
        let read = std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while !failed_r.load(Ordering::Relaxed) {
                match std::io::Read::read(&mut reader, &mut buf) {
                    Ok(0) => {}
                    Ok(n) => {
                        if !deliver(&events_r, &clock, LinkEvent::Bytes { bytes: buf[..n].to_vec(), from: None }) {
                            break;
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                    Err(e) => {
                        deliver(&events_r, &clock, LinkEvent::Down(format!("serial: {e}")));
                        break;
                    }
                }
            }
            failed_r.store(true, Ordering::Relaxed);
        });
        while !failed.load(Ordering::Relaxed) {
            match frames.try_recv() {
                Ok(frame) => {
                    if std::io::Write::write_all(&mut writer, &frame).is_err() {
                        break;
                    }
                }
                Err(mpsc::error::TryRecvError::Empty) => std::thread::sleep(Duration::from_millis(2)),
                Err(mpsc::error::TryRecvError::Disconnected) => {
                    failed.store(true, Ordering::Relaxed);
                    let _ = read.join();
                    return;
                }
            }
        }
        failed.store(true, Ordering::Relaxed);
        let _ = read.join();
    }
}
