//! The PTP/IP server: command and event channels over TCP, sessions, data
//! phases, and capture events sent after the reply.
//!
//! libgphoto2 times out every socket read after about 2.5 s whatever the
//! capture timeout, and a late reply desynchronises its stream for good, so
//! every request is answered at once; the shot itself is taken on another
//! thread, which announces it on the event channel when its files exist.

use crate::camera::{ec, op, rc, Answer, Faults, SimCamera};
use crate::wire::{container, packet, Packet, Reader, Request, Writer};
use std::collections::HashMap;
use std::io;
use std::net::{Ipv4Addr, Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tracing::{debug, info, warn};

/// Where the simulator listens; the default is any free port for both.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ServerConfig {
    /// Command port; 0 picks a free one.
    pub port: u16,
    /// Event port; `None` uses the command port for both channels (the host
    /// must then be given `ptpip:127.0.0.1:P:P`).
    pub event_port: Option<u16>,
}

/// The simulator's GUID in the Init Command Ack.
const GUID: [u8; 16] = *b"hemi-ptpip-sim-1";

struct Session {
    event: Mutex<Option<TcpStream>>,
    command: TcpStream,
    alive: AtomicBool,
}

impl Session {
    fn send_event(&self, code: u16, transaction: u32, params: &[u32]) -> bool {
        if !self.alive.load(Ordering::SeqCst) {
            return false;
        }
        let mut guard = self.event.lock().unwrap_or_else(|e| e.into_inner());
        match guard.as_mut() {
            Some(s) => container(packet::EVENT, code, transaction, params)
                .write_to(s)
                .is_ok(),
            None => false,
        }
    }

    fn close(&self) {
        self.alive.store(false, Ordering::SeqCst);
        let _ = self.command.shutdown(Shutdown::Both);
        if let Some(s) = self
            .event
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .as_ref()
        {
            let _ = s.shutdown(Shutdown::Both);
        }
    }
}

struct Shared {
    camera: Arc<SimCamera>,
    sessions: Mutex<HashMap<u32, Arc<Session>>>,
    next_id: AtomicU32,
    stop: AtomicBool,
    /// When the last operation request came (the auto-power-off timer).
    last_request: Mutex<Instant>,
    power_offs: AtomicU32,
    /// PTP sessions open now (OpenSession without CloseSession or the end
    /// of the connection), and the most ever open at once: a real body
    /// takes one, so a host that opens a second beside the first is a bug.
    open_sessions: Mutex<(u32, u32)>,
}

impl Shared {
    /// Counts a PTP session opened (`+1`) or closed (`-1`).
    fn session_count(&self, opened: bool) {
        let mut g = self.open_sessions.lock().unwrap_or_else(|e| e.into_inner());
        if opened {
            g.0 += 1;
            g.1 = g.1.max(g.0);
        } else {
            g.0 = g.0.saturating_sub(1);
        }
    }

    fn touch(&self) {
        *self.last_request.lock().unwrap_or_else(|e| e.into_inner()) = Instant::now();
    }
}

/// Switches the body off (closing every connection) once it has had no
/// request for `after`, as a DSLR's auto power off does.
fn power_watch(shared: Arc<Shared>, after: Duration) {
    while !shared.stop.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(20));
        let idle = shared
            .last_request
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .elapsed();
        if idle < after {
            continue;
        }
        let sessions = shared.sessions.lock().unwrap_or_else(|e| e.into_inner());
        if sessions.is_empty() {
            continue;
        }
        info!(
            idle_s = idle.as_secs_f64(),
            "auto power off: closing connections"
        );
        for s in sessions.values() {
            s.close();
        }
        drop(sessions);
        shared.power_offs.fetch_add(1, Ordering::SeqCst);
        shared.touch();
    }
}

/// A running simulator; dropping it stops the listeners and closes sessions.
pub struct SimServer {
    shared: Arc<Shared>,
    port: u16,
    event_port: u16,
    threads: Vec<JoinHandle<()>>,
}

impl SimServer {
    /// Binds 127.0.0.1 and starts serving `camera`.
    pub fn start(camera: SimCamera, config: ServerConfig) -> io::Result<SimServer> {
        let shared = Arc::new(Shared {
            camera: Arc::new(camera),
            sessions: Mutex::new(HashMap::new()),
            next_id: AtomicU32::new(1),
            stop: AtomicBool::new(false),
            last_request: Mutex::new(Instant::now()),
            power_offs: AtomicU32::new(0),
            open_sessions: Mutex::new((0, 0)),
        });
        let cmd = TcpListener::bind((Ipv4Addr::LOCALHOST, config.port))?;
        let port = cmd.local_addr()?.port();
        let mut listeners = vec![cmd];
        let event_port = match config.event_port {
            Some(p) if p != port => {
                let l = TcpListener::bind((Ipv4Addr::LOCALHOST, p))?;
                let p = l.local_addr()?.port();
                listeners.push(l);
                p
            }
            _ => port,
        };
        let mut threads = Vec::new();
        for l in listeners {
            l.set_nonblocking(true)?;
            let shared = shared.clone();
            threads.push(std::thread::spawn(move || accept_loop(l, shared)));
        }
        if shared.camera.config().power_switch.is_some() {
            let shared = shared.clone();
            threads.push(std::thread::spawn(move || {
                while !shared.stop.load(Ordering::SeqCst) {
                    if shared.camera.poll_power_switch() {
                        info!("power switch: the body is on again");
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
            }));
        }
        if let Some(after) = shared.camera.config().auto_power_off {
            let shared = shared.clone();
            threads.push(std::thread::spawn(move || power_watch(shared, after)));
        }
        info!(port, event_port, "PTP/IP camera simulator listening");
        Ok(SimServer {
            shared,
            port,
            event_port,
            threads,
        })
    }

    /// Command port.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Event port.
    pub fn event_port(&self) -> u16 {
        self.event_port
    }

    /// The libgphoto2 port string, `ptpip:127.0.0.1:P:E`.
    pub fn gphoto_port(&self) -> String {
        format!("ptpip:127.0.0.1:{}:{}", self.port, self.event_port)
    }

    /// The simulated camera (settings, files on the card).
    pub fn camera(&self) -> &Arc<SimCamera> {
        &self.shared.camera
    }

    /// Renders every later shot with `renderer` (see [`SimCamera::set_renderer`]).
    pub fn set_renderer(&self, renderer: Arc<dyn crate::ShotRenderer>) {
        self.shared.camera.set_renderer(renderer);
    }

    /// Changes the faults.
    pub fn set_faults(&self, f: impl FnOnce(&mut Faults)) {
        let faults = self.shared.camera.faults();
        let mut g = faults.lock().unwrap_or_else(|e| e.into_inner());
        f(&mut g);
    }

    /// Times the body has switched itself off (auto power off).
    pub fn power_offs(&self) -> u32 {
        self.shared.power_offs.load(Ordering::SeqCst)
    }

    /// PTP sessions open now.
    pub fn open_sessions(&self) -> u32 {
        self.shared
            .open_sessions
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .0
    }

    /// The most PTP sessions that were ever open at once.
    pub fn max_open_sessions(&self) -> u32 {
        self.shared
            .open_sessions
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .1
    }

    /// Open host connections.
    pub fn sessions(&self) -> usize {
        self.shared
            .sessions
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .len()
    }

    /// Stops listening and closes every connection.
    pub fn stop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        for s in self
            .shared
            .sessions
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .values()
        {
            s.close();
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }

    /// Serves until the process is killed.
    pub fn wait(mut self) {
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for SimServer {
    fn drop(&mut self) {
        self.stop();
    }
}

fn accept_loop(listener: TcpListener, shared: Arc<Shared>) {
    while !shared.stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((stream, peer)) => {
                let shared = shared.clone();
                std::thread::spawn(move || {
                    if let Err(e) = connection(stream, peer, shared) {
                        debug!(%peer, "connection ended: {e}");
                    }
                });
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(10))
            }
            Err(e) => {
                warn!("accept failed: {e}");
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
}

fn connection(mut stream: TcpStream, peer: SocketAddr, shared: Arc<Shared>) -> io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_nodelay(true)?;
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    let Some(first) = Packet::read_from(&mut stream)? else {
        return Ok(());
    };
    stream.set_read_timeout(None)?;
    match first.kind {
        // A body that dropped off answers nothing until power-cycled.
        _ if shared.camera.is_off() => {
            info!(%peer, "the body is off: connection closed");
            Ok(())
        }
        packet::INIT_COMMAND_REQUEST
            if shared
                .camera
                .faults()
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .exclusive
                && !shared
                    .sessions
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .is_empty() =>
        {
            warn!(%peer, "held by another host: refused");
            let mut w = Writer::default();
            w.u32(1);
            Packet {
                kind: packet::INIT_FAIL,
                payload: w.into_bytes(),
            }
            .write_to(&mut stream)
        }
        packet::INIT_COMMAND_REQUEST => command_connection(stream, peer, &first, &shared),
        packet::INIT_EVENT_REQUEST => event_connection(stream, &first, &shared),
        other => {
            warn!(%peer, kind = other, "unexpected first packet");
            let mut w = Writer::default();
            w.u32(1);
            Packet {
                kind: packet::INIT_FAIL,
                payload: w.into_bytes(),
            }
            .write_to(&mut stream)
        }
    }
}

/// A host's command connection: the session registered, the ack sent, the
/// commands served until the host leaves.
fn command_connection(
    mut stream: TcpStream,
    peer: SocketAddr,
    first: &Packet,
    shared: &Arc<Shared>,
) -> io::Result<()> {
    let mut r = Reader::new(&first.payload);
    for _ in 0..16 {
        r.u8()?;
    }
    let host = r.utf16z().unwrap_or_default();
    let id = shared.next_id.fetch_add(1, Ordering::SeqCst);
    // A connecting host wakes the body.
    shared.touch();
    info!(%peer, host, id, "host connected");
    let session = Arc::new(Session {
        event: Mutex::new(None),
        command: stream.try_clone()?,
        alive: AtomicBool::new(true),
    });
    shared
        .sessions
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .insert(id, session.clone());
    let mut w = Writer::default();
    w.u32(id);
    w.bytes(&GUID);
    w.utf16z(&shared.camera.config().model);
    w.u32(0x0001_0000);
    Packet {
        kind: packet::INIT_COMMAND_ACK,
        payload: w.into_bytes(),
    }
    .write_to(&mut stream)?;
    let mut open = false;
    let result = command_loop(&mut stream, &session, shared, &mut open);
    if open {
        shared.session_count(false);
    }
    session.close();
    shared
        .sessions
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .remove(&id);
    info!(id, "host disconnected");
    result
}

/// A host's event connection, joined to its command session.
fn event_connection(mut stream: TcpStream, first: &Packet, shared: &Arc<Shared>) -> io::Result<()> {
    let id = Reader::new(&first.payload).u32()?;
    let session = shared
        .sessions
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .get(&id)
        .cloned();
    let Some(session) = session else {
        let mut w = Writer::default();
        w.u32(1);
        Packet {
            kind: packet::INIT_FAIL,
            payload: w.into_bytes(),
        }
        .write_to(&mut stream)?;
        return Ok(());
    };
    // Ack before the stream is shared, so no event precedes it.
    Packet {
        kind: packet::INIT_EVENT_ACK,
        payload: Vec::new(),
    }
    .write_to(&mut stream)?;
    *session.event.lock().unwrap_or_else(|e| e.into_inner()) = Some(stream.try_clone()?);
    // The host never sends on this channel except probes; read until it closes.
    while let Some(p) = Packet::read_from(&mut stream)? {
        if p.kind == packet::PROBE_REQUEST {
            let mut g = session.event.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(s) = g.as_mut() {
                Packet {
                    kind: packet::PROBE_RESPONSE,
                    payload: Vec::new(),
                }
                .write_to(s)?;
            }
        }
    }
    Ok(())
}

fn read_data_phase(stream: &mut TcpStream) -> io::Result<Vec<u8>> {
    let start = Packet::read_from(stream)?
        .ok_or_else(|| io::Error::new(io::ErrorKind::UnexpectedEof, "no data phase"))?;
    if start.kind != packet::START_DATA {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("expected a start-data packet, got type {}", start.kind),
        ));
    }
    let mut r = Reader::new(&start.payload);
    r.u32()?;
    let total = r.u64()?;
    let mut data = Vec::with_capacity(total.min(1 << 20) as usize);
    loop {
        let p = Packet::read_from(stream)?
            .ok_or_else(|| io::Error::new(io::ErrorKind::UnexpectedEof, "data phase cut"))?;
        match p.kind {
            packet::DATA | packet::END_DATA => {
                data.extend_from_slice(p.payload.get(4..).unwrap_or(&[]));
                if p.kind == packet::END_DATA || data.len() as u64 >= total {
                    // libgphoto2 ends with an end-data packet; a host that
                    // sent only data packets is done once all bytes came.
                    if p.kind == packet::END_DATA {
                        return Ok(data);
                    }
                }
            }
            other => {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!("packet type {other} inside a data phase"),
                ))
            }
        }
    }
}

fn send_data(
    stream: &mut TcpStream,
    transaction: u32,
    data: &[u8],
    chunk: usize,
) -> io::Result<()> {
    let mut w = Writer::default();
    w.u32(transaction);
    w.u64(data.len() as u64);
    Packet {
        kind: packet::START_DATA,
        payload: w.into_bytes(),
    }
    .write_to(stream)?;
    let chunk = chunk.max(1);
    let mut pieces = data.chunks(chunk).peekable();
    if pieces.peek().is_none() {
        let mut w = Writer::default();
        w.u32(transaction);
        return Packet {
            kind: packet::END_DATA,
            payload: w.into_bytes(),
        }
        .write_to(stream);
    }
    while let Some(piece) = pieces.next() {
        let kind = if pieces.peek().is_some() {
            packet::DATA
        } else {
            packet::END_DATA
        };
        let mut payload = Vec::with_capacity(piece.len() + 4);
        payload.extend_from_slice(&transaction.to_le_bytes());
        payload.extend_from_slice(piece);
        Packet { kind, payload }.write_to(stream)?;
    }
    Ok(())
}

/// Serves one connection's requests; `open` says whether its PTP session
/// is open (also when the connection ends).
fn command_loop(
    stream: &mut TcpStream,
    session: &Arc<Session>,
    shared: &Arc<Shared>,
    open: &mut bool,
) -> io::Result<()> {
    let camera = &shared.camera;
    while let Some(p) = Packet::read_from(stream)? {
        match p.kind {
            packet::CMD_REQUEST => {}
            packet::PROBE_REQUEST => {
                Packet {
                    kind: packet::PROBE_RESPONSE,
                    payload: Vec::new(),
                }
                .write_to(stream)?;
                continue;
            }
            other => {
                warn!(kind = other, "ignoring packet on the command channel");
                continue;
            }
        }
        shared.touch();
        let req = Request::parse(&p.payload)?;
        let data_in = if req.data_phase == 2 {
            read_data_phase(stream)?
        } else {
            Vec::new()
        };
        debug!(code = format!("{:#06x}", req.code), params = ?req.params, "request");
        let delay = camera.reply_delay();
        if !delay.is_zero() {
            std::thread::sleep(delay);
        }
        let answer = match req.code {
            op::OPEN_SESSION if *open => Answer::Reply {
                code: rc::SESSION_ALREADY_OPEN,
                params: Vec::new(),
                data: None,
            },
            op::OPEN_SESSION => {
                *open = true;
                shared.session_count(true);
                Answer::Reply {
                    code: rc::OK,
                    params: Vec::new(),
                    data: None,
                }
            }
            op::CLOSE_SESSION => {
                if *open {
                    shared.session_count(false);
                }
                *open = false;
                Answer::Reply {
                    code: rc::OK,
                    params: Vec::new(),
                    data: None,
                }
            }
            op::GET_DEVICE_INFO => camera.handle(req.code, &req.params, &data_in, req.transaction),
            _ if !*open => Answer::Reply {
                code: rc::SESSION_NOT_OPEN,
                params: Vec::new(),
                data: None,
            },
            _ => camera.handle(req.code, &req.params, &data_in, req.transaction),
        };
        match answer {
            Answer::Reply { code, params, data } => {
                if let Some(d) = data {
                    send_data(stream, req.transaction, &d, camera.config().data_chunk)?;
                }
                container(packet::CMD_RESPONSE, code, req.transaction, &params).write_to(stream)?;
                // A real body also raises StoreFull on the event channel;
                // libgphoto2's capture loop ends on that event.
                if req.code == op::INITIATE_CAPTURE && code == rc::STORE_FULL {
                    session.send_event(
                        ec::STORE_FULL,
                        req.transaction,
                        &[crate::camera::STORAGE_ID],
                    );
                }
            }
            Answer::Drop => {
                info!("dropping the connection (fault)");
                session.close();
                return Ok(());
            }
            Answer::Capture {
                shot,
                delay,
                send_events,
                no_file,
            } => {
                container(packet::CMD_RESPONSE, rc::OK, req.transaction, &[]).write_to(stream)?;
                let (camera, session) = (camera.clone(), session.clone());
                let transaction = req.transaction;
                std::thread::spawn(move || {
                    std::thread::sleep(delay);
                    take_shot(&camera, &session, &shot, transaction, send_events, no_file);
                });
            }
        }
    }
    Ok(())
}

/// Stores a shot acknowledged earlier and announces it on the event
/// channel, or withholds what the fault asks.
fn take_shot(
    camera: &SimCamera,
    session: &Session,
    shot: &crate::ShotRequest,
    transaction: u32,
    send_events: bool,
    no_file: bool,
) {
    if no_file {
        info!(
            sequence = shot.sequence,
            "capture complete, no file (fault)"
        );
        session.send_event(ec::CAPTURE_COMPLETE, transaction, &[]);
        return;
    }
    match camera.store_shot(shot) {
        Ok(handles) if send_events && camera.announce_eos(&handles) => {}
        Ok(handles) if send_events => {
            for h in handles {
                session.send_event(ec::OBJECT_ADDED, transaction, &[h]);
            }
            session.send_event(ec::CAPTURE_COMPLETE, transaction, &[]);
        }
        Ok(_) => info!(
            sequence = shot.sequence,
            "shot stored, events withheld (hang fault)"
        ),
        Err(e) => {
            warn!("{e}");
            session.send_event(ec::CAPTURE_COMPLETE, transaction, &[]);
        }
    }
}
