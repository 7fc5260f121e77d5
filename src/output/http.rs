//! The status page's HTTP server: one thread, one readiness loop (mio) over non-blocking
//! sockets, every resource a stranger can take bounded. Hand-written because no small server
//! crate bounds all of them at once (tiny_http buffers headers without a limit, never times a
//! connection out, blocks every client behind one that does not read, and stops accepting for
//! good after one accept error); requests are parsed by httparse.
//!
//! - **Connections**: at most `max_connections`; when full, the connection that has waited
//!   longest without a complete request is closed to make room (a slow client is the first to
//!   go, a quick `/health` gets in).
//! - **Headers**: at most `max_header_bytes`, else 431; the whole request must arrive within
//!   `idle_timeout_s` of the connection (a slowloris client gets nothing by dribbling).
//! - **Responses**: written without blocking, as the client reads; a client that stops reading
//!   is closed after `idle_timeout_s`, and it never holds anyone else up.
//! - **One request per connection** (`Connection: close`): nothing pipelined is ever read.
//! - **Accept errors** (out of file descriptors): accepting pauses for 100 ms and goes on; the
//!   errors are counted and passed to `log`.

use mio::net::{TcpListener, TcpStream};
use mio::{Events, Interest, Poll, Token};
use std::collections::HashMap;
use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The server's bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub max_connections: usize,
    pub max_header_bytes: usize,
    pub idle_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_connections: 64,
            max_header_bytes: 8192,
            idle_timeout: Duration::from_secs(5),
        }
    }
}

/// What a handler answers.
pub struct Response {
    pub status: u16,
    pub content_type: &'static str,
    /// Extra headers (name, value).
    pub headers: Vec<(&'static str, String)>,
    /// Shared, so a large body (the frame's JPEG) is not copied per client.
    pub body: Arc<Vec<u8>>,
}

impl Response {
    pub fn text(status: u16, body: impl Into<String>) -> Self {
        Response {
            status,
            content_type: "text/plain; charset=utf-8",
            headers: Vec::new(),
            body: Arc::new(body.into().into_bytes()),
        }
    }
}

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        404 => "Not Found",
        405 => "Method Not Allowed",
        431 => "Request Header Fields Too Large",
        503 => "Service Unavailable",
        _ => "",
    }
}

enum State {
    Reading(Vec<u8>),
    Writing {
        head: Vec<u8>,
        body: Arc<Vec<u8>>,
        sent: usize,
    },
}

struct Conn {
    stream: TcpStream,
    state: State,
    deadline: Instant,
    /// Accept order: the eviction's "open longest" (a burst of accepts shares one `Instant`).
    seq: u64,
}

/// Counters, for tests and logs.
#[derive(Debug, Default, Clone, Copy)]
pub struct Stats {
    pub accepted: u64,
    pub evicted: u64,
    pub timed_out: u64,
    pub too_large: u64,
    pub accept_errors: u64,
}

const LISTENER: Token = Token(usize::MAX);

/// Serves `listener` until `stop`: `handler(method, path)` answers each request (HEAD is
/// answered as GET without the body). `log` receives one line per kind of trouble.
pub fn serve(
    listener: std::net::TcpListener,
    limits: Limits,
    stop: Arc<AtomicBool>,
    mut handler: impl FnMut(&str, &str) -> Response,
    log: impl Fn(&str),
) -> std::io::Result<Stats> {
    listener.set_nonblocking(true)?;
    let mut listener = TcpListener::from_std(listener);
    let mut poll = Poll::new()?;
    poll.registry()
        .register(&mut listener, LISTENER, Interest::READABLE)?;
    let mut events = Events::with_capacity(256);
    let mut conns: HashMap<usize, Conn> = HashMap::new();
    let mut next = 0usize;
    let mut stats = Stats::default();
    let mut accept_paused_until: Option<Instant> = None;
    // Connections waiting in the backlog: accepted a few per turn, and each turn reads what the
    // new ones sent before more are accepted, so that a flood of connections arriving together
    // cannot evict a client whose request is already there.
    let mut accept_pending = false;
    let per_turn = limits.max_connections.div_ceil(4).max(1);
    let mut seq = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let wait = if accept_pending && accept_paused_until.is_none() {
            Duration::ZERO
        } else {
            Duration::from_millis(50)
        };
        poll.poll(&mut events, Some(wait))?;
        let now = Instant::now();
        if accept_paused_until.is_some_and(|t| now >= t) {
            accept_paused_until = None;
            poll.registry()
                .register(&mut listener, LISTENER, Interest::READABLE)?;
        }
        let mut ready: Vec<usize> = Vec::new();
        for ev in events.iter() {
            if ev.token() == LISTENER {
                accept_pending = true;
            } else {
                ready.push(ev.token().0);
            }
        }
        let mut accepted = 0;
        while accept_pending && accept_paused_until.is_none() && accepted < per_turn {
            match listener.accept() {
                Ok((mut stream, _)) => {
                    accepted += 1;
                    stats.accepted += 1;
                    if conns.len() >= limits.max_connections {
                        evict_oldest_reader(&mut conns, &poll, &mut stats);
                    }
                    let id = next;
                    next = next.wrapping_add(1) % LISTENER.0;
                    seq += 1;
                    poll.registry().register(
                        &mut stream,
                        Token(id),
                        Interest::READABLE | Interest::WRITABLE,
                    )?;
                    conns.insert(
                        id,
                        Conn {
                            stream,
                            state: State::Reading(Vec::new()),
                            deadline: now + limits.idle_timeout,
                            seq,
                        },
                    );
                    ready.push(id);
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => accept_pending = false,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => {
                    // Out of file descriptors, most likely: the connection stays in the
                    // backlog, so pause accepting rather than spin on it.
                    stats.accept_errors += 1;
                    log(&format!(
                        "status page: cannot accept a connection ({e}); pausing 100 ms"
                    ));
                    poll.registry().deregister(&mut listener)?;
                    accept_paused_until = Some(now + Duration::from_millis(100));
                }
            }
        }
        for id in ready {
            let Some(c) = conns.get_mut(&id) else {
                continue;
            };
            let done = drive(c, &limits, &mut handler, &mut stats);
            if done {
                if let Some(mut c) = conns.remove(&id) {
                    let _ = poll.registry().deregister(&mut c.stream);
                }
            }
        }
        let expired: Vec<usize> = conns
            .iter()
            .filter(|(_, c)| now >= c.deadline)
            .map(|(k, _)| *k)
            .collect();
        for id in expired {
            if let Some(mut c) = conns.remove(&id) {
                stats.timed_out += 1;
                let _ = poll.registry().deregister(&mut c.stream);
            }
        }
    }
    Ok(stats)
}

/// Makes room: closes the connection open longest without a complete request (else the oldest).
fn evict_oldest_reader(conns: &mut HashMap<usize, Conn>, poll: &Poll, stats: &mut Stats) {
    let pick = conns
        .iter()
        .filter(|(_, c)| matches!(c.state, State::Reading(_)))
        .min_by_key(|(_, c)| c.seq)
        .or_else(|| conns.iter().min_by_key(|(_, c)| c.seq))
        .map(|(k, _)| *k);
    if let Some(mut c) = pick.and_then(|k| conns.remove(&k)) {
        stats.evicted += 1;
        let _ = poll.registry().deregister(&mut c.stream);
    }
}

/// Reads what has come and writes what can go; true when the connection is finished.
fn drive(
    c: &mut Conn,
    limits: &Limits,
    handler: &mut impl FnMut(&str, &str) -> Response,
    stats: &mut Stats,
) -> bool {
    if let State::Reading(buf) = &mut c.state {
        let mut chunk = [0u8; 2048];
        loop {
            match c.stream.read(&mut chunk) {
                Ok(0) => return true,
                Ok(n) => {
                    buf.extend_from_slice(&chunk[..n]);
                    if buf.len() > limits.max_header_bytes {
                        stats.too_large += 1;
                        let r = Response::text(431, "request headers too large\n");
                        c.state = respond(r, false);
                        break;
                    }
                    let mut headers = [httparse::EMPTY_HEADER; 32];
                    let mut req = httparse::Request::new(&mut headers);
                    match req.parse(buf) {
                        Ok(httparse::Status::Complete(_)) => {
                            let method = req.method.unwrap_or("").to_string();
                            let path = req.path.unwrap_or("/");
                            let path = path.split('?').next().unwrap_or("/").to_string();
                            let r = match method.as_str() {
                                "GET" | "HEAD" => handler("GET", &path),
                                _ => Response::text(405, "only GET and HEAD\n"),
                            };
                            c.state = respond(r, method == "HEAD");
                            break;
                        }
                        Ok(httparse::Status::Partial) => continue,
                        Err(_) => {
                            c.state = respond(Response::text(400, "bad request\n"), false);
                            break;
                        }
                    }
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => return false,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(_) => return true,
            }
        }
    }
    if let State::Writing { head, body, sent } = &mut c.state {
        loop {
            let total = head.len() + body.len();
            if *sent >= total {
                let _ = c.stream.flush();
                return true;
            }
            let part = if *sent < head.len() {
                &head[*sent..]
            } else {
                &body[*sent - head.len()..]
            };
            match c.stream.write(part) {
                Ok(0) => return true,
                Ok(n) => *sent += n,
                Err(e) if e.kind() == ErrorKind::WouldBlock => return false,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(_) => return true,
            }
        }
    }
    false
}

fn respond(r: Response, head_only: bool) -> State {
    let mut head = format!(
        "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\nConnection: close\r\n",
        r.status,
        reason(r.status),
        r.content_type,
        r.body.len()
    );
    for (k, v) in &r.headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str("\r\n");
    State::Writing {
        head: head.into_bytes(),
        body: if head_only {
            Arc::new(Vec::new())
        } else {
            r.body
        },
        sent: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpStream as StdStream;

    /// A server on loopback: `/big` is 4 MB, everything else a short "ok".
    fn start(
        limits: Limits,
    ) -> (
        std::net::SocketAddr,
        Arc<AtomicBool>,
        std::thread::JoinHandle<Stats>,
    ) {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let st = stop.clone();
        let big = Arc::new(vec![7u8; 4 << 20]);
        let h = std::thread::spawn(move || {
            serve(
                l,
                limits,
                st,
                move |_, path| match path {
                    "/big" => Response {
                        status: 200,
                        content_type: "application/octet-stream",
                        headers: Vec::new(),
                        body: big.clone(),
                    },
                    _ => Response::text(200, "ok\n"),
                },
                |_| {},
            )
            .unwrap()
        });
        (addr, stop, h)
    }

    /// GET /health on a fresh connection: (status line, seconds).
    fn health(addr: std::net::SocketAddr) -> (String, f64) {
        let t0 = Instant::now();
        let mut s = StdStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        s.write_all(b"GET /health HTTP/1.1\r\nHost: x\r\n\r\n")
            .unwrap();
        let mut out = Vec::new();
        let _ = s.read_to_end(&mut out);
        let line = String::from_utf8_lossy(&out)
            .lines()
            .next()
            .unwrap_or("")
            .to_string();
        (line, t0.elapsed().as_secs_f64())
    }

    /// This process's resident set now, MiB (Linux).
    fn rss_mib() -> f64 {
        std::fs::read_to_string("/proc/self/status")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("VmRSS:"))
                    .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
            })
            .map_or(f64::NAN, |kb| kb / 1024.0)
    }

    fn p99(mut v: Vec<f64>) -> f64 {
        v.sort_by(f64::total_cmp);
        v[(v.len() * 99 / 100).min(v.len() - 1)]
    }

    /// A client that pipelines requests for a 4 MB body and never reads holds nobody up; a
    /// flood of oversized headers is refused with 431; HEAD is answered.
    #[test]
    fn a_client_that_never_reads_and_a_header_flood_block_nobody() {
        let (addr, stop, h) = start(Limits::default());
        let rss0 = rss_mib();
        let mut deaf = StdStream::connect(addr).unwrap();
        for _ in 0..50 {
            if deaf
                .write_all(b"GET /big HTTP/1.1\r\nHost: x\r\n\r\n")
                .is_err()
            {
                break;
            }
        }
        let mut floods = Vec::new();
        for _ in 0..20 {
            let mut s = StdStream::connect(addr).unwrap();
            s.set_write_timeout(Some(Duration::from_millis(200)))
                .unwrap();
            let _ = s.write_all(b"GET / HTTP/1.1\r\nX-Flood: ");
            let _ = s.write_all(&vec![b'a'; 1 << 20]);
            floods.push(s);
        }
        let times: Vec<f64> = (0..50)
            .map(|_| {
                let (line, t) = health(addr);
                assert!(line.starts_with("HTTP/1.1 200"), "{line}");
                t
            })
            .collect();
        let mut s = StdStream::connect(addr).unwrap();
        s.write_all(b"HEAD /health HTTP/1.1\r\n\r\n").unwrap();
        let mut out = String::new();
        let _ = s.read_to_string(&mut out);
        assert!(
            out.starts_with("HTTP/1.1 200") && out.ends_with("\r\n\r\n"),
            "{out:?}"
        );
        let rss1 = rss_mib();
        stop.store(true, Ordering::Relaxed);
        let stats = h.join().unwrap();
        println!(
            "/health beside a deaf client and 20 header floods: p99 {:.1} ms; resident set \
             {rss0:.0} → {rss1:.0} MiB (the floods sent 20 MiB); {stats:?}",
            1e3 * p99(times.clone())
        );
        assert!(stats.too_large >= 1, "{stats:?}");
        assert!(p99(times) < 1.0);
        drop((deaf, floods));
    }

    /// 500 connections that send half a request and wait (slowloris): the server holds at most
    /// `max_connections`, closes the slowest first, and /health still answers.
    #[test]
    fn five_hundred_held_connections_do_not_starve_health() {
        let limits = Limits {
            idle_timeout: Duration::from_secs(2),
            ..Limits::default()
        };
        let (addr, stop, h) = start(limits);
        let mut held = Vec::new();
        for _ in 0..500 {
            if let Ok(mut s) = StdStream::connect(addr) {
                let _ = s.write_all(b"GET /health HTTP/1.1\r\nX-Slow: ");
                held.push(s);
            }
        }
        let times: Vec<f64> = (0..100)
            .map(|_| {
                let (line, t) = health(addr);
                assert!(line.starts_with("HTTP/1.1 200"), "{line}");
                t
            })
            .collect();
        // Past the idle timeout the held ones are gone too.
        std::thread::sleep(Duration::from_millis(2300));
        stop.store(true, Ordering::Relaxed);
        let stats = h.join().unwrap();
        println!(
            "/health beside 500 held connections: p99 {:.1} ms, max {:.1} ms; {stats:?}",
            1e3 * p99(times.clone()),
            1e3 * times.iter().cloned().fold(0.0, f64::max)
        );
        assert!(stats.evicted >= 400, "{stats:?}");
        assert!(p99(times) < 1.0);
        drop(held);
    }
}
