//! The scrape endpoint: a blocking HTTP/1.1 server on its own thread, one request per
//! connection. A scraper asks once every few seconds, so there is nothing for an async runtime
//! or a keep-alive to win; what matters is that a client which sends garbage, too much, or
//! nothing can neither hold the endpoint nor grow the daemon's memory:
//! - the request head is read into a fixed buffer ([`Limits::max_head`]) and parsed with
//!   `httparse`; a head that does not fit is answered 431, one that does not parse 400;
//! - each connection has a deadline ([`Limits::deadline`]) for reading the request and writing
//!   the answer, after which it is answered 408 or closed;
//! - at most [`Limits::max_connections`] are served at once, each on its own short-lived
//!   thread; more are answered 503 by the accepting thread straight away.
//!
//! The accepting socket is non-blocking and polled, and connection reads and writes wait in
//! short slices, so setting `stop` ends everything within about [`POLL`].
//!
//! With a [`Hub`] (`serve_with_view`) it also serves the camera preview: `GET /` is the page
//! (`preview.html`), `/cameras.json` what its script polls, `/cameras/<name>/jpeg` the newest
//! preview picture and `/cameras/<name>/mjpeg` a live `multipart/x-mixed-replace` stream. A
//! stream keeps its connection for as long as the client reads, so streams have limits of their
//! own: at most [`Limits::max_streams`] at once (more are answered 503, leaving the other
//! connection slots to scrapes), each picture must be taken by the client within
//! [`Limits::stream_write`] or the stream is dropped, and nothing is queued for it: it sends
//! the newest picture once the last one is written, so a slow client sees fewer frames.

use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use super::{parse_listen, Metrics, OPENMETRICS_TEXT, PROMETHEUS_TEXT};
use crate::error::{Error, Result};
use crate::view::{Feed, Hub, PreviewSource};

/// The preview page: one file, no build step, a small script that polls `/cameras.json`.
const PREVIEW_PAGE: &str = include_str!("preview.html");

/// Boundary of the MJPEG stream's parts.
const BOUNDARY: &str = "pinhole-frame";

/// A stream with no new picture sends the last one again this often: the write tells whether
/// the client is still there, so a vanished one frees its slot even when the camera is idle.
const STREAM_KEEPALIVE: Duration = Duration::from_secs(2);

/// A stream that has had nothing at all to send for this long ends (a camera that never
/// streams must not hold a slot forever); the page opens it again when the camera streams.
const STREAM_IDLE: Duration = Duration::from_secs(15);

/// How long `/cameras/<name>/jpeg` waits for a picture when there is none yet (or, for a
/// camera the view encodes itself, for a fresh one).
const STILL_WAIT: Duration = Duration::from_secs(3);

/// How often the accepting thread looks at `stop`, and the slice blocking reads and writes
/// wait in before they look at it again.
const POLL: Duration = Duration::from_millis(50);

#[derive(Clone, Copy, Debug)]
pub(crate) struct Limits {
    /// Bytes of request line and headers; Prometheus sends a few hundred.
    pub max_head: usize,
    /// From accept to the last byte of the answer.
    pub deadline: Duration,
    pub max_connections: usize,
    /// Preview streams at once (each holds a connection slot too).
    pub max_streams: usize,
    /// Longest a stream's client may take to read one picture.
    pub stream_write: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_head: 8 * 1024,
            deadline: Duration::from_secs(5),
            max_connections: 8,
            max_streams: 4,
            stream_write: Duration::from_secs(5),
        }
    }
}

/// What a connection reads and throws away after its answer, at most.
const LINGER_BYTES: usize = 1 << 20;

/// Header lines kept per request (httparse needs the space up front).
const MAX_HEADERS: usize = 32;

/// Serves `metrics` on `listen` (`IP:PORT`; port 0 picks a free port) until `stop` is set:
/// `GET /metrics` answers the scrape (OpenMetrics when the `Accept` header prefers it,
/// Prometheus text 0.0.4 otherwise), `GET /` points there. Returns the bound address and the
/// server thread, which ends within a fraction of a second of `stop`, connections included.
///
/// The loopback check is the config's ([`super::MetricsConfig::validate`]); this binds what it
/// is given.
pub fn serve(
    listen: &str,
    metrics: Arc<Metrics>,
    stop: Arc<AtomicBool>,
) -> Result<(SocketAddr, JoinHandle<()>)> {
    serve_with(listen, metrics, None, stop, Limits::default())
}

/// [`serve`], and with `view` the camera preview (`GET /`, `/cameras.json`,
/// `/cameras/<name>/jpeg`, `/cameras/<name>/mjpeg`).
pub fn serve_with_view(
    listen: &str,
    metrics: Arc<Metrics>,
    view: Option<Arc<Hub>>,
    stop: Arc<AtomicBool>,
) -> Result<(SocketAddr, JoinHandle<()>)> {
    serve_with(listen, metrics, view, stop, Limits::default())
}

pub(crate) fn serve_with(
    listen: &str,
    metrics: Arc<Metrics>,
    view: Option<Arc<Hub>>,
    stop: Arc<AtomicBool>,
    limits: Limits,
) -> Result<(SocketAddr, JoinHandle<()>)> {
    let addr = parse_listen(listen)?;
    let listener = TcpListener::bind(addr).map_err(|e| {
        Error::config(
            "metrics.listen",
            format!(
                "cannot listen on {addr}: {e}; if another process holds the port, stop it or \
                 pick another port"
            ),
        )
    })?;
    let bound = listener
        .local_addr()
        .and_then(|a| listener.set_nonblocking(true).map(|()| a))
        .map_err(|e| Error::config("metrics.listen", format!("{addr}: {e}")))?;
    let handle = thread::Builder::new()
        .name("metrics-http".into())
        .spawn(move || accept_loop(listener, metrics, view, stop, limits))
        .map_err(|e| Error::Invalid(format!("cannot start the metrics server thread: {e}")))?;
    Ok((bound, handle))
}

/// Counts a connection thread while it lives.
struct Active(Arc<AtomicUsize>);

impl Drop for Active {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// What every connection thread shares.
struct Shared {
    metrics: Arc<Metrics>,
    view: Option<Arc<Hub>>,
    limits: Limits,
    streams: Arc<AtomicUsize>,
}

fn accept_loop(
    listener: TcpListener,
    metrics: Arc<Metrics>,
    view: Option<Arc<Hub>>,
    stop: Arc<AtomicBool>,
    limits: Limits,
) {
    let active = Arc::new(AtomicUsize::new(0));
    let shared = Arc::new(Shared {
        metrics,
        view,
        limits,
        streams: Arc::new(AtomicUsize::new(0)),
    });
    while !stop.load(Ordering::Acquire) {
        let stream = match listener.accept() {
            Ok((stream, _peer)) => stream,
            // WouldBlock: nobody is connecting. Anything else (out of descriptors, a
            // connection reset before accept) is the client's or passes: wait and go on.
            Err(_) => {
                thread::sleep(POLL);
                continue;
            }
        };
        let deadline = Instant::now() + limits.deadline;
        if stream.set_nonblocking(false).is_err() {
            continue;
        }
        if active.load(Ordering::Acquire) >= limits.max_connections {
            let mut conn = Conn {
                stream,
                deadline,
                stop: &stop,
            };
            // Whatever of the request has arrived is read, so that closing does not reset the
            // connection before the client reads the answer; the accepting thread waits for
            // nothing more.
            conn.discard_arrived();
            let _ = conn.answer(
                503,
                "text/plain; charset=utf-8",
                b"busy: too many open connections to the metrics endpoint; try again\n",
                false,
            );
            continue;
        }
        active.fetch_add(1, Ordering::AcqRel);
        let guard = Active(Arc::clone(&active));
        let shared = Arc::clone(&shared);
        let stop = Arc::clone(&stop);
        let spawned = thread::Builder::new()
            .name("metrics-conn".into())
            .spawn(move || {
                let _guard = guard;
                let mut conn = Conn {
                    stream,
                    deadline,
                    stop: &stop,
                };
                if conn.serve_one(&shared).is_ok() {
                    conn.linger();
                }
            });
        // Not spawned: the closure (stream and guard) was dropped, the client sees a close.
        drop(spawned);
    }
    // Connections notice `stop` within one POLL slice.
    while active.load(Ordering::Acquire) > 0 {
        thread::sleep(POLL / 5);
    }
}

struct Conn<'a> {
    stream: TcpStream,
    deadline: Instant,
    stop: &'a AtomicBool,
}

enum Head {
    Complete,
    /// The client closed, the deadline passed or the daemon stops: nothing more to read.
    Gone,
    TimedOut,
    TooLarge,
}

impl Conn<'_> {
    /// How long the next blocking call may wait, `None` when it is time to give up.
    fn slice(&self) -> Option<Duration> {
        if self.stop.load(Ordering::Acquire) {
            return None;
        }
        let left = self.deadline.checked_duration_since(Instant::now())?;
        (!left.is_zero()).then(|| left.min(POLL))
    }

    fn serve_one(&mut self, shared: &Shared) -> io::Result<()> {
        let mut buf = vec![0u8; shared.limits.max_head];
        let mut len = 0;
        loop {
            let mut headers = [httparse::EMPTY_HEADER; MAX_HEADERS];
            let mut req = httparse::Request::new(&mut headers);
            match req.parse(&buf[..len]) {
                Ok(httparse::Status::Complete(_)) => {
                    let method = req.method.unwrap_or("");
                    let path = req.path.unwrap_or("");
                    let accept = req
                        .headers
                        .iter()
                        .filter(|h| h.name.eq_ignore_ascii_case("accept"))
                        .filter_map(|h| std::str::from_utf8(h.value).ok())
                        .any(prefers_openmetrics);
                    return self.respond(shared, method, path, accept);
                }
                Ok(httparse::Status::Partial) => {}
                Err(httparse::Error::TooManyHeaders) => {
                    return self.too_large();
                }
                Err(e) => {
                    let body = format!("bad request: {e}; this endpoint answers GET /metrics\n");
                    return self.answer(400, "text/plain; charset=utf-8", body.as_bytes(), false);
                }
            }
            match self.read_more(&mut buf, &mut len) {
                Head::Complete => {}
                Head::Gone => return Ok(()),
                Head::TimedOut => {
                    // Give the answer a moment of its own: the deadline is spent.
                    self.deadline = Instant::now() + POLL * 2;
                    return self.answer(
                        408,
                        "text/plain; charset=utf-8",
                        b"request timeout: the request did not arrive in time\n",
                        false,
                    );
                }
                Head::TooLarge => return self.too_large(),
            }
        }
    }

    /// `/cameras/<name>/jpeg` and `/cameras/<name>/mjpeg`.
    fn camera(&mut self, shared: &Shared, rest: &str, head_only: bool) -> io::Result<()> {
        let text = "text/plain; charset=utf-8";
        let Some((name, what)) = rest.split_once('/') else {
            return self.answer(
                404,
                text,
                b"not found: try /cameras/<name>/mjpeg\n",
                head_only,
            );
        };
        let feed = crate::share::validate_camera_name(name)
            .ok()
            .and_then(|()| shared.view.as_ref()?.feed(name));
        let Some(feed) = feed else {
            let body = format!("not found: no camera `{name}` (see /cameras.json)\n");
            return self.answer(404, text, body.as_bytes(), head_only);
        };
        match what {
            "jpeg" => {
                let _watching = feed.watch();
                let current = feed.latest();
                // A camera the view encodes itself has fresh pictures only while watched.
                let stale = current.is_none() || feed.source() == PreviewSource::Bridge;
                let after = current.as_ref().map_or(0, |p| p.serial);
                let picture = if stale {
                    feed.wait_newer(after, STILL_WAIT).or(current)
                } else {
                    current
                };
                match picture {
                    Some(p) => self.answer(200, "image/jpeg", &p.jpeg, head_only),
                    None => self.answer(
                        503,
                        text,
                        b"no picture yet: the camera is not streaming\n",
                        head_only,
                    ),
                }
            }
            "mjpeg" if head_only => self.answer(200, &mjpeg_type(), b"", true),
            "mjpeg" => {
                let streams = Arc::clone(&shared.streams);
                if streams.fetch_add(1, Ordering::AcqRel) >= shared.limits.max_streams {
                    streams.fetch_sub(1, Ordering::AcqRel);
                    return self.answer(
                        503,
                        text,
                        b"busy: too many preview streams open; close one and try again\n",
                        false,
                    );
                }
                let _slot = Active(streams);
                self.mjpeg_stream(&feed, shared.limits.stream_write)
            }
            _ => self.answer(
                404,
                text,
                b"not found: try /cameras/<name>/mjpeg\n",
                head_only,
            ),
        }
    }

    /// The MJPEG stream: the newest picture each time the client has taken the last one.
    /// Ends when the client does not take a picture within `write_limit` (it stopped reading,
    /// or vanished), on `stop`, or after [`STREAM_IDLE`] without anything to send.
    fn mjpeg_stream(&mut self, feed: &Arc<Feed>, write_limit: Duration) -> io::Result<()> {
        let _watching = feed.watch();
        self.deadline = Instant::now() + write_limit;
        let head = format!(
            "HTTP/1.1 200 OK\r\nContent-Type: {}\r\nCache-Control: no-store\r\n\
             Connection: close\r\n\r\n",
            mjpeg_type()
        );
        self.write_all(head.as_bytes())?;
        let mut sent = 0u64;
        let mut last_write = Instant::now();
        while !self.stop.load(Ordering::Acquire) {
            let picture = match feed.wait_newer(sent, POLL) {
                Some(p) => Some(p),
                None if last_write.elapsed() >= STREAM_KEEPALIVE => feed.latest(),
                None => None,
            };
            let Some(p) = picture else {
                if last_write.elapsed() >= STREAM_IDLE {
                    break;
                }
                continue;
            };
            self.deadline = Instant::now() + write_limit;
            let part = format!(
                "--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
                p.jpeg.len()
            );
            self.write_all(part.as_bytes())?;
            self.write_all(&p.jpeg)?;
            self.write_all(b"\r\n")?;
            sent = p.serial;
            last_write = Instant::now();
        }
        let _ = self.stream.shutdown(std::net::Shutdown::Both);
        Ok(())
    }

    fn too_large(&mut self) -> io::Result<()> {
        self.answer(
            431,
            "text/plain; charset=utf-8",
            b"request header fields too large for the metrics endpoint\n",
            false,
        )
    }

    /// Reads what the client sent next into `buf[*len..]`.
    fn read_more(&mut self, buf: &mut [u8], len: &mut usize) -> Head {
        if *len == buf.len() {
            return Head::TooLarge;
        }
        loop {
            let Some(wait) = self.slice() else {
                return if self.stop.load(Ordering::Acquire) {
                    Head::Gone
                } else {
                    Head::TimedOut
                };
            };
            if self.stream.set_read_timeout(Some(wait)).is_err() {
                return Head::Gone;
            }
            match self.stream.read(&mut buf[*len..]) {
                Ok(0) => return Head::Gone,
                Ok(n) => {
                    *len += n;
                    return Head::Complete;
                }
                Err(e) if is_wait(&e) => continue,
                Err(_) => return Head::Gone,
            }
        }
    }

    fn respond(&mut self, shared: &Shared, method: &str, path: &str, om: bool) -> io::Result<()> {
        let metrics = &*shared.metrics;
        let head_only = method == "HEAD";
        if method != "GET" && !head_only {
            return self.answer(
                405,
                "text/plain; charset=utf-8",
                b"method not allowed: this endpoint answers GET /metrics\n",
                false,
            );
        }
        let path = path.split(['?', '#']).next().unwrap_or("");
        match path {
            "/metrics" => {
                let (body, kind) = if om {
                    (metrics.render_openmetrics(), OPENMETRICS_TEXT)
                } else {
                    (metrics.render(), PROMETHEUS_TEXT)
                };
                self.answer(200, kind, body.as_bytes(), head_only)
            }
            "/" if shared.view.is_some() => self.answer(
                200,
                "text/html; charset=utf-8",
                PREVIEW_PAGE.as_bytes(),
                head_only,
            ),
            "/" => self.answer(
                200,
                "text/plain; charset=utf-8",
                b"pinhole metrics: scrape /metrics\n",
                head_only,
            ),
            "/cameras.json" if shared.view.is_some() => {
                let body = shared.view.as_deref().map(crate::view::cameras_json);
                self.answer(
                    200,
                    "application/json",
                    body.unwrap_or_default().as_bytes(),
                    head_only,
                )
            }
            p if shared.view.is_some() && p.starts_with("/cameras/") => {
                let rest = p.strip_prefix("/cameras/").unwrap_or_default();
                self.camera(shared, rest, head_only)
            }
            _ => self.answer(
                404,
                "text/plain; charset=utf-8",
                b"not found: the metrics are at /metrics\n",
                head_only,
            ),
        }
    }

    fn answer(&mut self, code: u16, kind: &str, body: &[u8], head_only: bool) -> io::Result<()> {
        let reason = match code {
            200 => "OK",
            400 => "Bad Request",
            404 => "Not Found",
            405 => "Method Not Allowed",
            408 => "Request Timeout",
            431 => "Request Header Fields Too Large",
            _ => "Service Unavailable",
        };
        let allow = if code == 405 {
            "Allow: GET, HEAD\r\n"
        } else {
            ""
        };
        let head = format!(
            "HTTP/1.1 {code} {reason}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\n{allow}\
             Cache-Control: no-store\r\nConnection: close\r\n\r\n",
            body.len()
        );
        self.write_all(head.as_bytes())?;
        if !head_only {
            self.write_all(body)?;
        }
        self.stream.flush()?;
        // Tell the client we are done, so it does not wait for more.
        let _ = self.stream.shutdown(std::net::Shutdown::Write);
        Ok(())
    }

    /// After the answer, reads what the client still sends (the rest of an oversized head, a
    /// body) until it closes, up to [`LINGER_BYTES`] and the deadline: closing a socket with
    /// unread data resets the connection, and the client could lose the answer.
    fn linger(&mut self) {
        let mut sink = [0u8; 4096];
        let mut left = LINGER_BYTES;
        while left > 0 {
            let Some(wait) = self.slice() else { return };
            if self.stream.set_read_timeout(Some(wait)).is_err() {
                return;
            }
            match self.stream.read(&mut sink) {
                Ok(0) => return,
                Ok(n) => left = left.saturating_sub(n),
                Err(e) if is_wait(&e) => {}
                Err(_) => return,
            }
        }
    }

    /// Reads, without waiting, what has already arrived.
    fn discard_arrived(&mut self) {
        if self.stream.set_nonblocking(true).is_err() {
            return;
        }
        let mut sink = [0u8; 4096];
        let mut left = LINGER_BYTES;
        while left > 0 {
            match self.stream.read(&mut sink) {
                Ok(n) if n > 0 => left = left.saturating_sub(n),
                _ => break,
            }
        }
        let _ = self.stream.set_nonblocking(false);
    }

    /// `write_all` that gives up at the deadline or on `stop` (a client that does not read).
    fn write_all(&mut self, mut data: &[u8]) -> io::Result<()> {
        while !data.is_empty() {
            let Some(wait) = self.slice() else {
                return Err(io::ErrorKind::TimedOut.into());
            };
            self.stream.set_write_timeout(Some(wait))?;
            match self.stream.write(data) {
                Ok(0) => return Err(io::ErrorKind::WriteZero.into()),
                Ok(n) => data = &data[n..],
                Err(e) if is_wait(&e) => {}
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }
}

fn mjpeg_type() -> String {
    format!("multipart/x-mixed-replace; boundary={BOUNDARY}")
}

fn is_wait(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
    )
}

/// Whether an `Accept` header ranks OpenMetrics text at least as high as Prometheus text, as
/// Prometheus' own scrape requests do (`application/openmetrics-text;version=1.0.0;q=0.5,
/// text/plain;version=0.0.4;q=0.4,*/*;q=0.1`). Only the media types and their `q` matter.
fn prefers_openmetrics(accept: &str) -> bool {
    let mut om: f32 = 0.0;
    let mut text: f32 = 0.0;
    for range in accept.split(',') {
        let mut parts = range.split(';');
        let kind = parts.next().unwrap_or("").trim().to_ascii_lowercase();
        let q = parts
            .filter_map(|p| p.trim().strip_prefix("q="))
            .filter_map(|q| q.trim().parse::<f32>().ok())
            .next()
            .unwrap_or(1.0);
        match kind.as_str() {
            "application/openmetrics-text" => om = om.max(q),
            "text/plain" | "text/*" | "*/*" => text = text.max(q),
            _ => {}
        }
    }
    om > 0.0 && om >= text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accept_header_negotiation() {
        let prom = "application/openmetrics-text;version=1.0.0;q=0.5,\
                    application/openmetrics-text;version=0.0.1;q=0.4,\
                    text/plain;version=0.0.4;q=0.3,*/*;q=0.2";
        assert!(prefers_openmetrics(prom));
        assert!(prefers_openmetrics("application/openmetrics-text"));
        assert!(!prefers_openmetrics("text/plain"));
        assert!(!prefers_openmetrics("*/*"));
        assert!(!prefers_openmetrics(""));
        assert!(!prefers_openmetrics(
            "application/openmetrics-text;q=0.2, text/plain;q=0.9"
        ));
        assert!(!prefers_openmetrics("application/openmetrics-text;q=0"));
    }

    fn exchange(addr: SocketAddr, request: &[u8]) -> String {
        let mut s = TcpStream::connect(addr).unwrap();
        s.write_all(request).unwrap();
        let mut out = String::new();
        s.read_to_string(&mut out).unwrap();
        out
    }

    /// A client that starts a request and never finishes it gets 408 at the deadline (that
    /// the server answers others meanwhile is `tests/metrics.rs`, with the real deadline).
    #[test]
    fn unfinished_request_times_out() {
        let stop = Arc::new(AtomicBool::new(false));
        let limits = Limits {
            deadline: Duration::from_millis(300),
            ..Limits::default()
        };
        let (addr, server) = serve_with(
            "127.0.0.1:0",
            Arc::new(Metrics::new()),
            None,
            stop.clone(),
            limits,
        )
        .unwrap();
        let mut slow = TcpStream::connect(addr).unwrap();
        slow.write_all(b"GET /metr").unwrap();
        let mut out = String::new();
        slow.read_to_string(&mut out).unwrap();
        assert!(out.starts_with("HTTP/1.1 408 "), "{out}");
        stop.store(true, Ordering::Release);
        server.join().unwrap();
    }

    fn preview_server(limits: Limits) -> (SocketAddr, Arc<AtomicBool>, JoinHandle<()>, Arc<Feed>) {
        let hub = Arc::new(Hub::new(None, |_: &str, _| {}));
        let feed = hub.add_feed("cam");
        let stop = Arc::new(AtomicBool::new(false));
        let (addr, server) = serve_with(
            "127.0.0.1:0",
            Arc::new(Metrics::new()),
            Some(hub),
            stop.clone(),
            limits,
        )
        .unwrap();
        (addr, stop, server, feed)
    }

    fn jpeg(n: u8) -> ::foxglove::bytes::Bytes {
        // Not a real JPEG: the server passes bytes on without looking at them.
        let mut v = vec![0xff, 0xd8];
        v.extend(std::iter::repeat_n(n, 64 * 1024));
        v.extend([0xff, 0xd9]);
        v.into()
    }

    /// The page, the JSON, a still and the stream; unknown cameras and paths are 404.
    #[test]
    fn preview_routes() {
        let (addr, stop, server, feed) = preview_server(Limits::default());
        let page = exchange(addr, b"GET / HTTP/1.1\r\n\r\n");
        assert!(
            page.starts_with("HTTP/1.1 200 ") && page.contains("text/html"),
            "{page}"
        );
        assert!(page.contains("/cameras.json"));
        feed.set_preview(42, 8, 4, 0, jpeg(1));
        let json = exchange(addr, b"GET /cameras.json HTTP/1.1\r\n\r\n");
        let body = json.split("\r\n\r\n").nth(1).unwrap();
        let v: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(v["cameras"][0]["name"], "cam");
        assert_eq!(v["cameras"][0]["preview"]["sequence"], 42);
        for bad in [
            "/cameras/nope/jpeg",
            "/cameras/cam/what",
            "/cameras/cam",
            "/cameras/../jpeg",
        ] {
            let out = exchange(addr, format!("GET {bad} HTTP/1.1\r\n\r\n").as_bytes());
            assert!(out.starts_with("HTTP/1.1 404 "), "{bad}: {out}");
        }
        let mut s = TcpStream::connect(addr).unwrap();
        s.write_all(b"GET /cameras/cam/jpeg HTTP/1.1\r\n\r\n")
            .unwrap();
        let mut out = Vec::new();
        s.read_to_end(&mut out).unwrap();
        assert!(out.starts_with(b"HTTP/1.1 200 "));
        assert!(out.ends_with(&[0xff, 0xd9]));
        // The stream: the newest picture, then the next one as it comes.
        let mut s = TcpStream::connect(addr).unwrap();
        s.write_all(b"GET /cameras/cam/mjpeg HTTP/1.1\r\n\r\n")
            .unwrap();
        let mut got = Vec::new();
        let mut buf = [0u8; 65536];
        let parts = |g: &[u8]| g.windows(15).filter(|w| w == b"--pinhole-frame").count();
        std::thread::sleep(Duration::from_millis(200));
        feed.set_preview(43, 8, 4, 0, jpeg(2));
        while parts(&got) < 2 {
            let n = s.read(&mut buf).unwrap();
            assert!(n > 0);
            got.extend_from_slice(&buf[..n]);
        }
        assert!(got.starts_with(b"HTTP/1.1 200 OK\r\nContent-Type: multipart/x-mixed-replace"));
        drop(s);
        stop.store(true, Ordering::Release);
        server.join().unwrap();
    }

    /// Streams past the limit get 503; a stream whose client never reads is dropped at its
    /// write limit, which frees the slot; nothing waits for it meanwhile.
    #[test]
    fn stalled_streams_are_dropped_and_bounded() {
        let limits = Limits {
            max_streams: 2,
            stream_write: Duration::from_millis(500),
            ..Limits::default()
        };
        let (addr, stop, server, feed) = preview_server(limits);
        let open = || {
            let mut s = socket_with_small_buffer(addr);
            s.write_all(b"GET /cameras/cam/mjpeg HTTP/1.1\r\n\r\n")
                .unwrap();
            s
        };
        let stalled: Vec<TcpStream> = (0..2).map(|_| open()).collect();
        std::thread::sleep(Duration::from_millis(200));
        let busy = exchange(addr, b"GET /cameras/cam/mjpeg HTTP/1.1\r\n\r\n");
        assert!(busy.starts_with("HTTP/1.1 503 "), "{busy}");
        // Scrapes still have their slots.
        let scrape = exchange(addr, b"GET /metrics HTTP/1.1\r\n\r\n");
        assert!(scrape.starts_with("HTTP/1.1 200 "), "{scrape}");
        // Pictures keep coming; the stalled clients' sockets fill and their writes time out.
        let t0 = Instant::now();
        let mut served = false;
        let mut n = 0u8;
        while t0.elapsed() < Duration::from_secs(20) {
            n = n.wrapping_add(1);
            feed.set_preview(u64::from(n), 8, 4, 0, jpeg(n));
            std::thread::sleep(Duration::from_millis(20));
            if n.is_multiple_of(25) {
                let mut s = TcpStream::connect(addr).unwrap();
                s.write_all(b"GET /cameras/cam/mjpeg HTTP/1.1\r\n\r\n")
                    .unwrap();
                let mut head = [0u8; 12];
                if s.read_exact(&mut head).is_ok() && head.starts_with(b"HTTP/1.1 200") {
                    served = true;
                    break;
                }
            }
        }
        assert!(served, "the stalled streams were never dropped");
        drop(stalled);
        stop.store(true, Ordering::Release);
        server.join().unwrap();
    }

    fn socket_with_small_buffer(addr: SocketAddr) -> TcpStream {
        // std has no SO_RCVBUF setter: through libc, before connect, so the window stays small.
        use std::os::fd::FromRawFd;
        unsafe {
            let fd = libc::socket(libc::AF_INET, libc::SOCK_STREAM, 0);
            assert!(fd >= 0);
            let size: libc::c_int = 4096;
            libc::setsockopt(
                fd,
                libc::SOL_SOCKET,
                libc::SO_RCVBUF,
                (&size as *const libc::c_int).cast(),
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            );
            let std::net::IpAddr::V4(ip) = addr.ip() else {
                panic!("v4 only")
            };
            let sa = libc::sockaddr_in {
                sin_family: libc::AF_INET as libc::sa_family_t,
                sin_port: addr.port().to_be(),
                sin_addr: libc::in_addr {
                    s_addr: u32::from(ip).to_be(),
                },
                sin_zero: [0; 8],
            };
            let r = libc::connect(
                fd,
                (&sa as *const libc::sockaddr_in).cast(),
                std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t,
            );
            assert_eq!(r, 0);
            TcpStream::from_raw_fd(fd)
        }
    }

    /// Past the connection limit a client is told to come back; the server is not held.
    #[test]
    fn too_many_connections_get_503() {
        let stop = Arc::new(AtomicBool::new(false));
        let limits = Limits {
            max_connections: 2,
            ..Limits::default()
        };
        let (addr, server) = serve_with(
            "127.0.0.1:0",
            Arc::new(Metrics::new()),
            None,
            stop.clone(),
            limits,
        )
        .unwrap();
        let mut held = Vec::new();
        for _ in 0..2 {
            let mut s = TcpStream::connect(addr).unwrap();
            s.write_all(b"GET / HTTP/1.1\r\n").unwrap();
            held.push(s);
        }
        // Connections are accepted in the order they were made, and counted when accepted.
        // (This one sends nothing, so its close is clean whenever its request would arrive.)
        let answer = exchange(addr, b"");
        assert!(answer.starts_with("HTTP/1.1 503 "), "{answer}");
        // Finishing one frees its slot.
        held[0].write_all(b"\r\n").unwrap();
        let mut out = String::new();
        held[0].read_to_string(&mut out).unwrap();
        assert!(out.starts_with("HTTP/1.1 200 "), "{out}");
        stop.store(true, Ordering::Release);
        // Stopping ends the connection still held open.
        server.join().unwrap();
        let mut rest = String::new();
        let _ = held[1].read_to_string(&mut rest);
        assert!(rest.is_empty(), "{rest}");
    }
}
