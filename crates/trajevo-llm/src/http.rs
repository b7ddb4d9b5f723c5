//! What every HTTP provider shares: the client (User-Agent, connect timeout), the key, sending with
//! the failure classified (unreachable vs transient), reading a body under the size limit and the
//! timeouts, server-sent events, and the retry headers.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime};

use tokio::time::Instant;

use crate::retry::AttemptError;
use crate::{ClientOptions, Fault, LlmError};

/// Sent with every request: providers ask for one (and some throttle anonymous clients harder).
pub(crate) const USER_AGENT: &str = concat!("trajevo-rs/", env!("CARGO_PKG_VERSION"));

/// Longest error text kept from a provider's refusal.
pub(crate) const MAX_ERROR_CHARS: usize = 500;

/// An API key that never shows in Debug output or logs.
#[derive(Clone)]
pub(crate) struct ApiKey(pub(crate) String);

impl fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("ApiKey(***)")
    }
}

/// Reads the key from the environment variable `llm.api_key_env` names (none when it is empty).
pub(crate) fn read_key(options: &ClientOptions, keyless_servers: &str) -> Result<Option<ApiKey>, LlmError> {
    if options.api_key_env.is_empty() {
        return Ok(None);
    }
    match std::env::var(&options.api_key_env) {
        Ok(k) if !k.trim().is_empty() => Ok(Some(ApiKey(k.trim().to_string()))),
        _ => Err(LlmError::Setup(format!(
            "the environment variable {} (llm.api_key_env) holds no API key; export it, or set llm.api_key_env = \"\" \
             for a server that needs none ({keyless_servers})",
            options.api_key_env
        ))),
    }
}

/// What to check when a provider refuses the key (HTTP 401): where it came from, or that none was sent.
pub(crate) fn key_hint(key: Option<&ApiKey>, key_env: &str) -> String {
    match (key, key_env.is_empty()) {
        (None, _) => "No API key was sent (llm.api_key_env is empty): set llm.api_key_env to the variable that holds \
                      the key"
            .into(),
        (Some(_), false) => format!("Check the API key in ${key_env} (llm.api_key_env)"),
        (Some(_), true) => "Check the API key given to the client".into(),
    }
}

/// Removes the key from text a server sent back (an error that quotes the `Authorization` header, an
/// echoing proxy) before it is shown, journaled or kept: the key is a secret even from the run folder.
#[derive(Clone, Default)]
pub(crate) struct Scrubber(Option<String>);

impl fmt::Debug for Scrubber {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Scrubber(***)")
    }
}

impl Scrubber {
    /// Keys shorter than this are placeholders (`EMPTY`, `ollama`), not secrets; replacing them would
    /// only garble answers.
    const MIN_SECRET: usize = 8;

    pub(crate) fn new(key: Option<&ApiKey>) -> Scrubber {
        Scrubber(key.map(|k| k.0.clone()).filter(|k| k.len() >= Self::MIN_SECRET))
    }

    pub(crate) fn clean(&self, text: &str) -> String {
        match &self.0 {
            Some(key) if text.contains(key.as_str()) => text.replace(key.as_str(), "[the API key]"),
            _ => text.to_string(),
        }
    }

    pub(crate) fn clean_error(&self, err: LlmError) -> LlmError {
        match err {
            LlmError::Permanent { status, message, hint } => {
                LlmError::Permanent { status, message: self.clean(&message), hint: self.clean(&hint) }
            }
            LlmError::Exhausted { last, spent } => LlmError::Exhausted { last: self.clean(&last), spent },
            LlmError::Unavailable { message, hint } => {
                LlmError::Unavailable { message: self.clean(&message), hint: self.clean(&hint) }
            }
            LlmError::Setup(message) => LlmError::Setup(self.clean(&message)),
            other => other,
        }
    }
}

/// Same-origin redirects followed within one request before it counts as a loop.
const MAX_REDIRECTS: usize = 5;

/// How much of an unusable body a message shows (escaped).
const BODY_SHOWN: usize = 120;

/// The reqwest client of a provider, and whether its server ever answered.
///
/// Invariants: no API key crosses origins (reqwest follows no redirect by itself; [`Http::send`]
/// follows a 307 or 308 only to the origin the request went to, and refuses every other redirect,
/// naming where it pointed); and every request ends within `timeout` of being sent, streamed or not
/// (a stream that keeps talking without finishing included), a stream silent for `idle` sooner.
#[derive(Debug)]
pub(crate) struct Http {
    pub(crate) client: reqwest::Client,
    /// The whole of one request: the response head, and its whole body or stream.
    pub(crate) timeout: Duration,
    /// The longest silence within a streamed answer.
    pub(crate) idle: Duration,
    pub(crate) max_response_bytes: usize,
    /// Until one answer came back, a refused connection or a failed DNS lookup means a wrong URL
    /// (fatal); after that, a server restarting.
    reached: AtomicBool,
}

impl Http {
    pub(crate) fn new(options: &ClientOptions) -> Result<Http, LlmError> {
        let client = reqwest::Client::builder()
            .user_agent(USER_AGENT)
            .connect_timeout(Duration::from_secs(10))
            // Redirects are followed by `send`, within the origin only: reqwest's own policy strips
            // `Authorization` on a cross-origin hop but keeps any other header (Anthropic's
            // `x-api-key`), and turns a POST into a GET on a 301/302/303.
            .redirect(reqwest::redirect::Policy::none())
            .referer(false)
            .build()
            .map_err(|e| LlmError::Setup(format!("HTTP client: {e}")))?;
        Ok(Http {
            client,
            timeout: Duration::from_secs_f64(options.request_timeout_s),
            idle: Duration::from_secs_f64(options.stream_idle_timeout_s),
            max_response_bytes: options.max_response_bytes,
            reached: AtomicBool::new(false),
        })
    }

    /// When a request sent now must have ended.
    pub(crate) fn deadline(&self) -> Instant {
        Instant::now() + self.timeout
    }

    /// Sends the request and waits for the response head (before `deadline`), following a 307 or 308
    /// that stays within the request's origin (scheme, host and port), at most [`MAX_REDIRECTS`]
    /// times; any other redirect is a permanent error that names its `Location`.
    pub(crate) async fn send(
        &self,
        builder: reqwest::RequestBuilder,
        deadline: Instant,
    ) -> Result<reqwest::Response, AttemptError> {
        let mut request = builder.build().map_err(|e| {
            AttemptError::Fatal(LlmError::Setup(format!("cannot build the request: {}", error_chain(&e))))
        })?;
        let origin = request.url().origin();
        let mut hops = 0;
        loop {
            let url = request.url().to_string();
            // The body is bytes (JSON), so the request always clones.
            let again = request.try_clone();
            let response = match tokio::time::timeout_at(deadline, self.client.execute(request)).await {
                Err(_) => {
                    return Err(AttemptError::transient(
                        Fault::Timeout,
                        format!(
                            "no answer from {url} within {:.0} s (llm.request_timeout_s)",
                            self.timeout.as_secs_f64()
                        ),
                    ));
                }
                Ok(Err(e)) => return Err(self.send_error(&e, &url)),
                Ok(Ok(response)) => response,
            };
            self.reached.store(true, Ordering::Relaxed);
            let status = response.status().as_u16();
            if !(300..400).contains(&status) {
                return Ok(response);
            }
            let location = response
                .headers()
                .get(reqwest::header::LOCATION)
                .and_then(|v| v.to_str().ok())
                .and_then(|l| response.url().join(l).ok());
            match (status, location, again) {
                (307 | 308, Some(to), Some(mut next)) if to.origin() == origin && hops < MAX_REDIRECTS => {
                    hops += 1;
                    *next.url_mut() = to;
                    request = next;
                }
                (_, location, _) => return Err(redirect_error(status, &url, location.as_ref(), hops)),
            }
        }
    }

    /// A failed send. Only a refused connection or a failed name lookup, before the server ever
    /// answered, means the URL is wrong; a connection that opened and then closed (a reset, a proxy
    /// dropping it, a server restarting) is a transient fault like any other.
    fn send_error(&self, e: &reqwest::Error, url: &str) -> AttemptError {
        if e.is_timeout() {
            return AttemptError::transient(
                Fault::Timeout,
                format!("no answer from {url} in time: {}", error_chain(e)),
            );
        }
        if e.is_connect() && unreachable(e) && !self.reached.load(Ordering::Relaxed) {
            return AttemptError::Fatal(LlmError::Permanent {
                status: 0,
                message: format!("cannot connect to {url}: {}", error_chain(e)),
                hint: "Check llm.base_url (it should end in the API version, e.g. https://api.openai.com/v1) and that \
                       the server is running"
                    .into(),
            });
        }
        AttemptError::transient(Fault::Connection, format!("the connection to {url} failed: {}", error_chain(e)))
    }

    /// The whole body, within the size limit, before `deadline`.
    pub(crate) async fn body(
        &self,
        response: &mut reqwest::Response,
        deadline: Instant,
    ) -> Result<Vec<u8>, AttemptError> {
        // A body declared over the limit is refused before a byte of it is read (a slow link would
        // otherwise make it a timeout).
        if let Some(declared) = response.content_length() {
            self.check_size(usize::try_from(declared).unwrap_or(usize::MAX))?;
        }
        let mut bytes = Vec::new();
        while let Some(chunk) = self.chunk(response, deadline, None).await? {
            self.check_size(bytes.len() + chunk.len())?;
            bytes.extend_from_slice(&chunk);
        }
        Ok(bytes)
    }

    /// The next piece of the body, or `None` at its end: a timeout at `deadline` (the request's), or
    /// after `idle` without a byte (a stream's silence), whichever comes first.
    async fn chunk(
        &self,
        response: &mut reqwest::Response,
        deadline: Instant,
        idle: Option<Duration>,
    ) -> Result<Option<Vec<u8>>, AttemptError> {
        let quiet = idle.map(|i| Instant::now() + i).filter(|q| *q < deadline);
        match tokio::time::timeout_at(quiet.unwrap_or(deadline), response.chunk()).await {
            Err(_) if quiet.is_some() => Err(AttemptError::transient(
                Fault::Timeout,
                format!("the stream was silent for {:.0} s (llm.stream_idle_timeout_s)", self.idle.as_secs_f64()),
            )),
            Err(_) => Err(AttemptError::transient(
                Fault::Timeout,
                format!(
                    "the answer was not complete {:.0} s after the request (llm.request_timeout_s){}",
                    self.timeout.as_secs_f64(),
                    if idle.is_some() { "; a longer streamed answer needs a larger llm.request_timeout_s" } else { "" }
                ),
            )),
            Ok(Ok(chunk)) => Ok(chunk.map(|c| c.to_vec())),
            Ok(Err(e)) if e.is_timeout() => {
                Err(AttemptError::transient(Fault::Timeout, "timed out reading the answer".into()))
            }
            Ok(Err(e)) => Err(AttemptError::transient(
                Fault::Connection,
                format!("connection lost mid-answer: {}", error_chain(&e)),
            )),
        }
    }

    /// Whether a response is a server-sent event stream.
    pub(crate) fn is_event_stream(response: &reqwest::Response) -> bool {
        response
            .headers()
            .get(reqwest::header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|v| v.starts_with("text/event-stream"))
    }

    /// The events of the stream's next piece, and whether the stream ended with it. The piece must
    /// come within `idle` of the one before and the stream end before `deadline`; the whole stream
    /// stays within the size limit.
    pub(crate) async fn next_events(
        &self,
        response: &mut reqwest::Response,
        sse: &mut SseReader,
        deadline: Instant,
    ) -> Result<(Vec<SseEvent>, bool), AttemptError> {
        match self.chunk(response, deadline, Some(self.idle)).await? {
            Some(bytes) => {
                sse.received += bytes.len();
                self.check_size(sse.received)?;
                Ok((sse.feed(&bytes), false))
            }
            None => Ok((sse.finish().into_iter().collect(), true)),
        }
    }

    pub(crate) fn check_size(&self, len: usize) -> Result<(), AttemptError> {
        if len > self.max_response_bytes {
            return Err(AttemptError::transient(
                Fault::TooLarge,
                format!("response over the {} byte limit (llm.max_response_bytes)", self.max_response_bytes),
            ));
        }
        Ok(())
    }
}

/// A redirect not followed: another origin, a method change, a loop or no `Location`. Permanent: the
/// same request gets the same answer.
fn redirect_error(status: u16, url: &str, location: Option<&reqwest::Url>, hops: usize) -> AttemptError {
    let permanent = |message: String, hint: String| AttemptError::Fatal(LlmError::Permanent { status, message, hint });
    let Some(to) = location else {
        return permanent(
            format!("{url} answered with a redirect without a usable Location header"),
            "Check llm.base_url".into(),
        );
    };
    let from = reqwest::Url::parse(url).ok();
    let base = |to: &reqwest::Url| {
        // Where llm.base_url would point if the API moved there: the Location without the endpoint.
        let text = to.as_str();
        ["/chat/completions", "/messages"]
            .iter()
            .find_map(|suffix| text.strip_suffix(suffix))
            .map(|b| format!(" (llm.base_url = \"{b}\")"))
            .unwrap_or_default()
    };
    // 301, 302 and 303 turn a POST into a GET in every client that follows them.
    let method_change =
        if matches!(status, 301..=303) { ", and following it would turn the POST into a GET" } else { "" };
    if from.as_ref().is_some_and(|f| f.scheme() == "http" && to.scheme() == "https") {
        return permanent(
            format!(
                "{url} redirected to {to}: the server wants https://. The redirect was not followed: the API key \
                 goes only where llm.base_url points{method_change}"
            ),
            format!("llm.base_url says http:// where the server wants https://: use the https:// address{}", base(to)),
        );
    }
    if let Some(origin) = from.as_ref().map(|f| f.origin()).filter(|o| *o != to.origin()) {
        return permanent(
            format!(
                "{url} redirected to {to}, another origin than {}. The redirect was not followed: the API key goes \
                 only where llm.base_url points{method_change}",
                origin.ascii_serialization()
            ),
            format!("If the API now lives there, set llm.base_url to it{}", base(to)),
        );
    }
    if matches!(status, 307 | 308) {
        return permanent(
            format!("{url} redirected the request {} times in a row, the last time to {to}: a redirect loop", hops + 1),
            "Check llm.base_url, and the server or proxy behind it".into(),
        );
    }
    let why = if method_change.is_empty() {
        format!(" (HTTP {status}: only a 307 or 308 is followed)")
    } else {
        ", as it would turn the POST into a GET".into()
    };
    permanent(
        format!("{url} redirected to {to}; the redirect was not followed{why}"),
        format!("Set llm.base_url to where it points{}", base(to)),
    )
}

/// What came back, for a message about an answer that cannot be used: its content type and encoding,
/// its size, and its first bytes, escaped (control characters and bytes that are not UTF-8 as
/// `\n`, `\x1f`).
pub(crate) fn describe_body(headers: &reqwest::header::HeaderMap, bytes: &[u8]) -> String {
    let header = |name| headers.get(name).map(|v| String::from_utf8_lossy(v.as_bytes()).into_owned());
    let mut parts = vec![format!("content-type {}", header(reqwest::header::CONTENT_TYPE).unwrap_or("none".into()))];
    if let Some(encoding) = header(reqwest::header::CONTENT_ENCODING) {
        parts.push(format!("content-encoding {encoding}"));
    }
    parts.push(format!("{} bytes", bytes.len()));
    let shown = &bytes[..bytes.len().min(BODY_SHOWN)];
    let more = if bytes.len() > BODY_SHOWN { "..." } else { "" };
    format!("{}, starting \"{}\"{more}", parts.join(", "), escape(shown))
}

fn escape(bytes: &[u8]) -> String {
    let mut out = String::new();
    for chunk in bytes.utf8_chunks() {
        for c in chunk.valid().chars() {
            match c {
                '\n' => out.push_str("\\n"),
                '\r' => out.push_str("\\r"),
                '\t' => out.push_str("\\t"),
                '"' => out.push_str("\\\""),
                '\\' => out.push_str("\\\\"),
                c if c.is_ascii_control() => out.push_str(&format!("\\x{:02x}", c as u32)),
                c if c.is_control() => out.push_str(&format!("\\u{{{:x}}}", c as u32)),
                c => out.push(c),
            }
        }
        for b in chunk.invalid() {
            out.push_str(&format!("\\x{b:02x}"));
        }
    }
    out
}

/// An HTTP 200 body that is not JSON at all and never will be on a retry: compressed bytes nobody
/// asked for (no `Accept-Encoding` is sent), or a web page (a login page, a proxy's portal). `None`
/// for anything else (JSON cut short is a transient fault).
pub(crate) fn unusable_body(headers: &reqwest::header::HeaderMap, bytes: &[u8], api: &str) -> Option<AttemptError> {
    let encoding = headers.get(reqwest::header::CONTENT_ENCODING).and_then(|v| v.to_str().ok()).unwrap_or("");
    let content_type =
        headers.get(reqwest::header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("").to_ascii_lowercase();
    let start = bytes.iter().position(|b| !b.is_ascii_whitespace()).map(|i| &bytes[i..]).unwrap_or_default();
    let compressed = !matches!(encoding.trim(), "" | "identity") || bytes.starts_with(&[0x1f, 0x8b]);
    let page = content_type.starts_with("text/html")
        || content_type.starts_with("application/xhtml")
        || start.first() == Some(&b'<');
    let (what, hint) = if compressed {
        (
            "the answer is compressed (gzip or another encoding), which was not asked for",
            "A proxy between here and the API re-encodes answers: check it, or llm.base_url",
        )
    } else if page {
        (
            "the answer is a web page, not the API's JSON",
            "llm.base_url probably points at a login page, a proxy's portal or a website rather than the API \
             (it should end in the API version, e.g. /v1)",
        )
    } else if !start.is_empty() && !matches!(start[0], b'{' | b'[') {
        ("the answer is not JSON", "Check that llm.base_url points at the API")
    } else {
        return None;
    };
    Some(AttemptError::Fatal(LlmError::Permanent {
        status: 200,
        message: format!("{what} ({}; {api} expected)", describe_body(headers, bytes)),
        hint: hint.into(),
    }))
}

/// A refused connection or a failed name lookup, somewhere in the error's chain.
fn unreachable(e: &reqwest::Error) -> bool {
    let mut source: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(s) = source {
        if let Some(io) = s.downcast_ref::<std::io::Error>() {
            if matches!(io.kind(), std::io::ErrorKind::ConnectionRefused | std::io::ErrorKind::AddrNotAvailable) {
                return true;
            }
        }
        // hyper-util's connector names its lookup failures so.
        if s.to_string().starts_with("dns error") {
            return true;
        }
        source = s.source();
    }
    false
}

pub(crate) fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        let part = s.to_string();
        // reqwest and hyper repeat their source's words in their own.
        if !text.contains(&part) {
            text.push_str(": ");
            text.push_str(&part);
        }
        source = s.source();
    }
    text
}

/// How long the server asks to wait: `retry-after-ms` (milliseconds; OpenAI's and Azure's) first,
/// then `retry-after` as delta-seconds or as an HTTP date (relative to `now`).
pub(crate) fn retry_after(headers: &reqwest::header::HeaderMap, now: SystemTime) -> Option<Duration> {
    let header = |name: &str| headers.get(name).and_then(|v| v.to_str().ok());
    if let Some(ms) = header("retry-after-ms").and_then(|v| v.trim().parse::<f64>().ok()) {
        if ms.is_finite() && ms >= 0.0 {
            return Some(Duration::from_secs_f64(ms / 1000.0));
        }
    }
    header("retry-after").and_then(|v| parse_retry_after(v, now))
}

/// `Retry-After`: delta-seconds, or an HTTP date (IMF-fixdate, RFC 850 or asctime; a date in the past
/// means now).
pub(crate) fn parse_retry_after(value: &str, now: SystemTime) -> Option<Duration> {
    let value = value.trim();
    if let Ok(s) = value.parse::<f64>() {
        return (s.is_finite() && s >= 0.0).then(|| Duration::from_secs_f64(s));
    }
    let at = parse_http_date(value)?;
    Some(at.duration_since(now).unwrap_or(Duration::ZERO))
}

fn parse_http_date(value: &str) -> Option<SystemTime> {
    // IMF-fixdate is RFC 2822 with GMT; RFC 850 and asctime dates are obsolete but still allowed.
    let parsed = chrono::DateTime::parse_from_rfc2822(value)
        .map(|d| d.timestamp())
        .ok()
        .or_else(|| {
            chrono::NaiveDateTime::parse_from_str(value, "%A, %d-%b-%y %H:%M:%S GMT")
                .ok()
                .map(|d| d.and_utc().timestamp())
        })
        .or_else(|| {
            chrono::NaiveDateTime::parse_from_str(value, "%a %b %e %H:%M:%S %Y").ok().map(|d| d.and_utc().timestamp())
        })?;
    let secs = u64::try_from(parsed).ok()?;
    Some(SystemTime::UNIX_EPOCH + Duration::from_secs(secs))
}

/// One server-sent event: its `event:` name (if any) and its `data:` lines joined.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct SseEvent {
    pub(crate) event: Option<String>,
    pub(crate) data: String,
}

/// Splits a `text/event-stream` body into events as its bytes arrive (comment lines, such as
/// OpenRouter's `: OPENROUTER PROCESSING` and DeepSeek's `: keep-alive`, are skipped).
#[derive(Debug, Default)]
pub(crate) struct SseReader {
    /// Bytes of the stream so far (for the size limit).
    received: usize,
    pending: Vec<u8>,
    current: SseEvent,
    has_data: bool,
}

impl SseReader {
    pub(crate) fn feed(&mut self, bytes: &[u8]) -> Vec<SseEvent> {
        self.pending.extend_from_slice(bytes);
        let mut events = Vec::new();
        while let Some(end) = self.pending.iter().position(|&b| b == b'\n') {
            let line: Vec<u8> = self.pending.drain(..=end).collect();
            let line = String::from_utf8_lossy(&line);
            let line = line.trim_end_matches(['\n', '\r']);
            if line.is_empty() {
                if self.has_data || self.current.event.is_some() {
                    events.push(std::mem::take(&mut self.current));
                    self.has_data = false;
                }
                continue;
            }
            if line.starts_with(':') {
                continue;
            }
            let (field, value) =
                line.split_once(':').map(|(f, v)| (f, v.strip_prefix(' ').unwrap_or(v))).unwrap_or((line, ""));
            match field {
                "event" => self.current.event = Some(value.to_string()),
                "data" => {
                    if self.has_data {
                        self.current.data.push('\n');
                    }
                    self.current.data.push_str(value);
                    self.has_data = true;
                }
                _ => {}
            }
        }
        events
    }

    /// The event left when the stream ends without its blank line.
    pub(crate) fn finish(&mut self) -> Option<SseEvent> {
        let rest = std::mem::take(&mut self.pending);
        let mut events = self.feed_tail(&rest);
        events.pop()
    }

    fn feed_tail(&mut self, rest: &[u8]) -> Vec<SseEvent> {
        let mut tail = rest.to_vec();
        tail.extend_from_slice(b"\n\n");
        self.feed(&tail)
    }
}

/// The text of a JSON value that is either a string or a list of parts (`[{"type": "text", "text":
/// ...}]`, as Mistral and some proxies send): the text parts joined, other parts (images, thinking)
/// left out.
pub(crate) fn text_of(value: &serde_json::Value) -> Option<String> {
    match value {
        serde_json::Value::String(s) => Some(s.clone()),
        serde_json::Value::Array(parts) => Some(
            parts
                .iter()
                .filter_map(|p| match p {
                    serde_json::Value::String(s) => Some(s.as_str()),
                    p if matches!(p["type"].as_str(), Some("text" | "output_text") | None) => p["text"].as_str(),
                    _ => None,
                })
                .collect(),
        ),
        _ => None,
    }
}

/// A provider's message, cut to a length that fits a line of the report.
pub(crate) fn short(text: &str) -> String {
    text.trim().chars().take(MAX_ERROR_CHARS).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retry_after_reads_ms_seconds_and_dates() {
        let now = SystemTime::UNIX_EPOCH + Duration::from_secs(1_445_412_480); // Wed, 21 Oct 2015 07:28:00 GMT
        assert_eq!(parse_retry_after(" 3 ", now), Some(Duration::from_secs(3)));
        assert_eq!(parse_retry_after("0.5", now), Some(Duration::from_millis(500)));
        assert_eq!(parse_retry_after("Wed, 21 Oct 2015 07:28:30 GMT", now), Some(Duration::from_secs(30)));
        assert_eq!(parse_retry_after("Wednesday, 21-Oct-15 07:29:00 GMT", now), Some(Duration::from_secs(60)));
        assert_eq!(parse_retry_after("Wed Oct 21 07:28:10 2015", now), Some(Duration::from_secs(10)));
        // A date in the past: now.
        assert_eq!(parse_retry_after("Wed, 21 Oct 2015 07:00:00 GMT", now), Some(Duration::ZERO));
        assert_eq!(parse_retry_after("-1", now), None);
        assert_eq!(parse_retry_after("soon", now), None);
        let mut headers = reqwest::header::HeaderMap::new();
        headers.insert("retry-after", "1".parse().unwrap());
        headers.insert("retry-after-ms", "2500".parse().unwrap());
        assert_eq!(retry_after(&headers, now), Some(Duration::from_millis(2500)));
    }

    #[test]
    fn sse_events_split_across_chunks_with_comments() {
        let mut r = SseReader::default();
        let mut got = r.feed(b": OPENROUTER PROCESSING\n\ndata: {\"a\"");
        assert!(got.is_empty());
        got.extend(r.feed(b":1}\r\n\r\nevent: message_stop\ndata: {}\n\ndata: [DONE]"));
        got.extend(r.finish());
        let data: Vec<&str> = got.iter().map(|e| e.data.as_str()).collect();
        assert_eq!(data, ["{\"a\":1}", "{}", "[DONE]"]);
        assert_eq!(got[1].event.as_deref(), Some("message_stop"));
    }

    #[test]
    fn text_parts_are_joined_and_others_left_out() {
        let v = serde_json::json!([{"type": "text", "text": "a"}, {"type": "image_url", "image_url": {}}, {"type": "text", "text": "b"}]);
        assert_eq!(text_of(&v).as_deref(), Some("ab"));
        assert_eq!(text_of(&serde_json::json!("x")).as_deref(), Some("x"));
        assert_eq!(text_of(&serde_json::Value::Null), None);
    }

    #[test]
    fn the_key_is_scrubbed_and_placeholders_are_not() {
        let s = Scrubber::new(Some(&ApiKey("sk-abcdefgh123".into())));
        assert_eq!(s.clean("Bearer sk-abcdefgh123 is bad"), "Bearer [the API key] is bad");
        let placeholder = Scrubber::new(Some(&ApiKey("EMPTY".into())));
        assert_eq!(placeholder.clean("EMPTY answer"), "EMPTY answer");
    }
}
