//! A bad network link on loopback, in userspace: the sandbox kernel has no
//! `sch_netem`, so loss, delay, a bandwidth cap and stalls are applied by a
//! proxy between the robot's zenoh session and the server's.
//!
//! * UDP (`udp/` endpoints): every datagram from the robot is a zenoh batch
//!   of up to 64 KB. On a real 1500-byte-MTU path it travels as
//!   `ceil(len / 1480)` IP fragments and is lost if any one is, so the proxy
//!   drops it with probability `1 - (1 - p)^fragments` for a per-packet loss
//!   `p`. Loopback's 64 KiB MTU would otherwise hide that cost.
//! * TCP (`tcp/` endpoints): TCP repairs losses itself; what a congested or
//!   fading WiFi link does to zenoh is slow its socket down until zenoh's
//!   `Drop` congestion control discards messages. The proxy reads from the
//!   robot no faster than the bandwidth cap (the kernel's buffers then fill
//!   and push back into zenoh) and can stop reading for periodic stalls.
//!
//! Impairments start only when [`LossyLink::enable`] is called, so sessions
//! can be opened over a clean link first. Only the robot-to-server direction
//! is rate-limited; both directions get the delay (and, for UDP, the loss).
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::{
    collections::HashMap,
    net::SocketAddr,
    sync::{
        atomic::{AtomicBool, AtomicU64, Ordering},
        Arc, Mutex,
    },
    time::Duration,
};

use tokio::{
    io::{AsyncReadExt, AsyncWriteExt},
    net::{TcpSocket, TcpStream, UdpSocket},
    sync::mpsc,
    task::JoinHandle,
    time::Instant,
};

/// IP payload bytes per packet on a 1500-byte-MTU path.
const PACKET_PAYLOAD_BYTES: usize = 1480;
/// Proxy-side TCP receive buffer: small, so the cap pushes back into zenoh
/// instead of filling megabytes of loopback buffer.
const TCP_PROXY_RCVBUF_BYTES: u32 = 64 * 1024;
/// Read granularity of the TCP pump (sets the shaping resolution).
const TCP_CHUNK_BYTES: usize = 4096;

/// What the link does to traffic once enabled.
#[derive(Debug, Clone, Copy, Default)]
pub struct Impairment {
    /// Loss probability of each 1500-byte IP packet (UDP only).
    pub packet_loss: f64,
    /// One-way delay, both directions.
    pub delay: Duration,
    /// Robot-to-server bandwidth cap, bytes per second.
    pub rate_bytes_per_s: Option<f64>,
    /// UDP: a datagram that would wait longer than this for the capped link
    /// is tail-dropped (the router queue of the emulated link).
    pub queue_limit: Duration,
    /// TCP: every `.0` the robot-to-server direction stops for `.1`.
    pub stall: Option<(Duration, Duration)>,
}

/// Robot-to-server traffic since [`LossyLink::enable`].
#[derive(Debug, Default)]
pub struct LinkCounters {
    /// Bytes delivered to the server side.
    pub forwarded_bytes: AtomicU64,
    /// UDP datagrams (or TCP chunks) delivered.
    pub forwarded_units: AtomicU64,
    /// UDP datagrams lost to packet loss.
    pub lost_datagrams: AtomicU64,
    /// UDP datagrams tail-dropped by the rate cap.
    pub queue_dropped_datagrams: AtomicU64,
    /// Bytes of all dropped datagrams.
    pub dropped_bytes: AtomicU64,
}

impl LinkCounters {
    fn reset(&self) {
        for counter in [
            &self.forwarded_bytes,
            &self.forwarded_units,
            &self.lost_datagrams,
            &self.queue_dropped_datagrams,
            &self.dropped_bytes,
        ] {
            counter.store(0, Ordering::Relaxed);
        }
    }
}

/// A seeded, reproducible loss pattern.
#[derive(Debug)]
struct Rng(rand_chacha::ChaCha8Rng);

impl Rng {
    fn new(seed: u64) -> Self {
        Self(rand::SeedableRng::seed_from_u64(seed))
    }

    fn next_f64(&mut self) -> f64 {
        rand::Rng::gen(&mut self.0)
    }
}

#[derive(Debug)]
struct Shared {
    impairment: Impairment,
    enabled: AtomicBool,
    enabled_at: Mutex<Option<Instant>>,
    counters: LinkCounters,
}

impl Shared {
    fn active(&self) -> bool {
        self.enabled.load(Ordering::Acquire)
    }

    /// How long the forward direction must still stall, if in a stall.
    fn stall_left(&self, now: Instant) -> Option<Duration> {
        let (period, length) = self.impairment.stall?;
        let since = now.duration_since((*self.enabled_at.lock().ok()?)?);
        let into = Duration::from_nanos((since.as_nanos() % period.as_nanos().max(1)) as u64);
        (into < length).then(|| length - into)
    }
}

/// A running proxy; its tasks stop when it is dropped.
#[derive(Debug)]
pub struct LossyLink {
    /// Where the robot connects.
    pub addr: SocketAddr,
    shared: Arc<Shared>,
    tasks: Arc<Mutex<Vec<JoinHandle<()>>>>,
}

impl Drop for LossyLink {
    fn drop(&mut self) {
        if let Ok(tasks) = self.tasks.lock() {
            tasks.iter().for_each(JoinHandle::abort);
        }
    }
}

impl LossyLink {
    fn new(addr: SocketAddr, impairment: Impairment) -> Self {
        Self {
            addr,
            shared: Arc::new(Shared {
                impairment,
                enabled: AtomicBool::new(false),
                enabled_at: Mutex::new(None),
                counters: LinkCounters::default(),
            }),
            tasks: Arc::new(Mutex::new(Vec::new())),
        }
    }

    /// Starts impairing and zeroes the counters.
    pub fn enable(&self) {
        self.shared.counters.reset();
        if let Ok(mut at) = self.shared.enabled_at.lock() {
            *at = Some(Instant::now());
        }
        self.shared.enabled.store(true, Ordering::Release);
    }

    /// Robot-to-server counters since [`LossyLink::enable`].
    pub fn counters(&self) -> &LinkCounters {
        &self.shared.counters
    }

    fn spawn(&self, task: impl std::future::Future<Output = ()> + Send + 'static) {
        let handle = tokio::spawn(task);
        if let Ok(mut tasks) = self.tasks.lock() {
            tasks.push(handle);
        }
    }

    /// A UDP proxy on 127.0.0.1 in front of `upstream`.
    pub async fn udp(
        upstream: SocketAddr,
        impairment: Impairment,
        seed: u64,
    ) -> std::io::Result<Self> {
        let front = Arc::new(UdpSocket::bind("127.0.0.1:0").await?);
        let link = Self::new(front.local_addr()?, impairment);
        let shared = link.shared.clone();
        let tasks = link.tasks.clone();
        link.spawn(async move {
            let mut rng = Rng::new(seed);
            let mut free_at = Instant::now();
            let mut clients: HashMap<SocketAddr, mpsc::Sender<(Instant, Vec<u8>)>> = HashMap::new();
            let mut buf = vec![0u8; 65_536];
            while let Ok((len, client)) = front.recv_from(&mut buf).await {
                if let std::collections::hash_map::Entry::Vacant(slot) = clients.entry(client) {
                    match udp_back_channel(
                        front.clone(),
                        client,
                        upstream,
                        shared.clone(),
                        seed ^ 0xABCD,
                    )
                    .await
                    {
                        Ok((tx, handles)) => {
                            slot.insert(tx);
                            if let Ok(mut t) = tasks.lock() {
                                t.extend(handles);
                            }
                        }
                        Err(_) => continue,
                    }
                }
                let Some(tx) = clients.get(&client) else {
                    continue;
                };
                let now = Instant::now();
                let mut deliver_at = now;
                if shared.active() {
                    let imp = shared.impairment;
                    let fragments = len.div_ceil(PACKET_PAYLOAD_BYTES).max(1) as i32;
                    let survive = (1.0 - imp.packet_loss).powi(fragments);
                    let counters = &shared.counters;
                    if rng.next_f64() >= survive {
                        counters.lost_datagrams.fetch_add(1, Ordering::Relaxed);
                        counters
                            .dropped_bytes
                            .fetch_add(len as u64, Ordering::Relaxed);
                        continue;
                    }
                    if let Some(rate) = imp.rate_bytes_per_s {
                        let departure =
                            free_at.max(now) + Duration::from_secs_f64(len as f64 / rate);
                        if departure.duration_since(now) > imp.queue_limit {
                            counters
                                .queue_dropped_datagrams
                                .fetch_add(1, Ordering::Relaxed);
                            counters
                                .dropped_bytes
                                .fetch_add(len as u64, Ordering::Relaxed);
                            continue;
                        }
                        free_at = departure;
                        deliver_at = departure;
                    }
                    deliver_at += imp.delay;
                    counters
                        .forwarded_bytes
                        .fetch_add(len as u64, Ordering::Relaxed);
                    counters.forwarded_units.fetch_add(1, Ordering::Relaxed);
                }
                // A full delay line means the emulated queue overflowed.
                let _ = tx.try_send((deliver_at, buf[..len].to_vec()));
            }
        });
        Ok(link)
    }

    /// A TCP proxy on 127.0.0.1 in front of `upstream`.
    pub async fn tcp(upstream: SocketAddr, impairment: Impairment) -> std::io::Result<Self> {
        let socket = TcpSocket::new_v4()?;
        socket.set_recv_buffer_size(TCP_PROXY_RCVBUF_BYTES)?;
        socket.bind("127.0.0.1:0".parse().map_err(std::io::Error::other)?)?;
        let listener = socket.listen(16)?;
        let link = Self::new(listener.local_addr()?, impairment);
        let shared = link.shared.clone();
        let tasks = link.tasks.clone();
        link.spawn(async move {
            while let Ok((inbound, _)) = listener.accept().await {
                let Ok(outbound) = TcpStream::connect(upstream).await else {
                    continue;
                };
                let _ = inbound.set_nodelay(true);
                let _ = outbound.set_nodelay(true);
                let (in_read, in_write) = inbound.into_split();
                let (out_read, out_write) = outbound.into_split();
                let handles = [
                    tokio::spawn(tcp_pump(in_read, out_write, shared.clone(), true)),
                    tokio::spawn(tcp_pump(out_read, in_write, shared.clone(), false)),
                ];
                if let Ok(mut t) = tasks.lock() {
                    t.extend(handles);
                }
            }
        });
        Ok(link)
    }
}

/// The server-facing socket of one UDP client, its delay line, and the
/// server-to-robot direction.
async fn udp_back_channel(
    front: Arc<UdpSocket>,
    client: SocketAddr,
    upstream: SocketAddr,
    shared: Arc<Shared>,
    seed: u64,
) -> std::io::Result<(mpsc::Sender<(Instant, Vec<u8>)>, Vec<JoinHandle<()>>)> {
    let back = Arc::new(UdpSocket::bind("127.0.0.1:0").await?);
    back.connect(upstream).await?;
    let (tx, mut rx) = mpsc::channel::<(Instant, Vec<u8>)>(4096);
    let forward_out = back.clone();
    let forward = tokio::spawn(async move {
        while let Some((at, datagram)) = rx.recv().await {
            tokio::time::sleep_until(at).await;
            let _ = forward_out.send(&datagram).await;
        }
    });
    let (rtx, mut rrx) = mpsc::channel::<(Instant, Vec<u8>)>(4096);
    let reverse_out = front.clone();
    let reverse_line = tokio::spawn(async move {
        while let Some((at, datagram)) = rrx.recv().await {
            tokio::time::sleep_until(at).await;
            let _ = reverse_out.send_to(&datagram, client).await;
        }
    });
    let reverse = tokio::spawn(async move {
        let mut rng = Rng::new(seed);
        let mut buf = vec![0u8; 65_536];
        while let Ok(len) = back.recv(&mut buf).await {
            let mut at = Instant::now();
            if shared.active() {
                let fragments = len.div_ceil(PACKET_PAYLOAD_BYTES).max(1) as i32;
                if rng.next_f64() >= (1.0 - shared.impairment.packet_loss).powi(fragments) {
                    continue;
                }
                at += shared.impairment.delay;
            }
            let _ = rtx.try_send((at, buf[..len].to_vec()));
        }
    });
    Ok((tx, vec![forward, reverse_line, reverse]))
}

/// Copies one TCP direction through a delay line; the robot-to-server
/// direction (`forward`) is also rate-capped and stalled.
async fn tcp_pump(
    mut from: tokio::net::tcp::OwnedReadHalf,
    mut to: tokio::net::tcp::OwnedWriteHalf,
    shared: Arc<Shared>,
    forward: bool,
) {
    let (tx, mut rx) = mpsc::channel::<(Instant, Vec<u8>)>(1024);
    let writer = tokio::spawn(async move {
        while let Some((at, chunk)) = rx.recv().await {
            tokio::time::sleep_until(at).await;
            if to.write_all(&chunk).await.is_err() {
                break;
            }
        }
    });
    let mut free_at = Instant::now();
    let mut buf = vec![0u8; TCP_CHUNK_BYTES];
    loop {
        if forward && shared.active() {
            if let Some(left) = shared.stall_left(Instant::now()) {
                tokio::time::sleep(left).await;
            }
        }
        let len = match from.read(&mut buf).await {
            Ok(0) | Err(_) => break,
            Ok(len) => len,
        };
        let mut at = Instant::now();
        if shared.active() {
            let imp = shared.impairment;
            if let (true, Some(rate)) = (forward, imp.rate_bytes_per_s) {
                // Hold the bytes for their serialisation time before reading
                // more: that is what makes the cap push back into zenoh.
                let departure = free_at.max(at) + Duration::from_secs_f64(len as f64 / rate);
                free_at = departure;
                tokio::time::sleep_until(departure).await;
                at = departure;
            }
            at += imp.delay;
            if forward {
                let counters = &shared.counters;
                counters
                    .forwarded_bytes
                    .fetch_add(len as u64, Ordering::Relaxed);
                counters.forwarded_units.fetch_add(1, Ordering::Relaxed);
            }
        }
        if tx.send((at, buf[..len].to_vec())).await.is_err() {
            break;
        }
    }
    drop(tx);
    let _ = writer.await;
}
