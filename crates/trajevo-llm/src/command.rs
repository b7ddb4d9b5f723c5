//! `provider = "command"`: any local program answers. Nothing it starts outlives its call or the
//! run (see `sys.rs` for how, and for what this machine may not allow).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWriteExt};

use crate::http::Scrubber;
use crate::layers::{Layers, Reply};
use crate::retry::AttemptError;
use crate::sys::{self, Containment};
use crate::{ChatRequest, ChatResponse, ClientOptions, CostMeter, Fault, LlmClient, LlmError, Outcome, RetryPolicy};

/// The environment variable that marks every process of one call (`<pid>-<n>`, unique on the host
/// while this process lives): how the fallback finds what a call left behind.
pub(crate) const MARKER_VAR: &str = "TRAJEVO_LLM_CALL";

/// Runs the configured command once per call (retried like HTTP faults).
#[derive(Debug, Clone)]
pub struct CommandClient {
    argv: Vec<String>,
    env: Vec<(String, String)>,
    timeout: Duration,
    layers: Arc<Layers>,
    max_response_bytes: usize,
    /// Try a PID namespace per call (off only to test the fallback).
    namespace: bool,
}

impl CommandClient {
    pub fn new(options: &ClientOptions, meter: Arc<CostMeter>) -> Result<CommandClient, LlmError> {
        let command = options.command.as_ref().filter(|c| !c.argv.is_empty()).ok_or_else(|| {
            LlmError::Setup("provider = \"command\" needs [llm.command] argv = [\"program\", ...]".into())
        })?;
        Ok(CommandClient {
            argv: command.argv.clone(),
            env: command.env.iter().map(|(k, v)| (k.clone(), v.clone())).collect(),
            timeout: Duration::from_secs_f64(options.request_timeout_s),
            // A program has no key to leak; its output is its own.
            layers: Arc::new(Layers::new(options, meter, Scrubber::default())),
            max_response_bytes: options.max_response_bytes,
            namespace: true,
        })
    }

    /// How this machine lets a command's processes be contained: runs `sh -c :` the way a call runs
    /// its command, and tells what it got.
    pub async fn containment() -> Containment {
        let mut cmd = tokio::process::Command::new("sh");
        cmd.args(["-c", ":"]).stdin(std::process::Stdio::null()).process_group(0).kill_on_drop(true);
        let Ok(report) = sys::contain(&mut cmd, true) else { return Containment::ProcessGroup };
        let Ok(mut child) = cmd.spawn() else { return Containment::ProcessGroup };
        let got = sys::reported(&report).unwrap_or(Containment::ProcessGroup);
        let _ = child.wait().await;
        got
    }

    /// Runs calls without a namespace, as where none is allowed (to test the fallback).
    #[cfg(test)]
    fn without_namespace(mut self) -> CommandClient {
        self.namespace = false;
        self
    }

    /// Retries by `policy` instead of `max_retries`. Call it before cloning the client.
    pub fn with_policy(mut self, policy: RetryPolicy) -> CommandClient {
        Layers::unshared(&mut self.layers).set_policy(policy);
        self
    }

    async fn attempt(&self, request: &ChatRequest) -> Result<Reply, AttemptError> {
        static CALLS: AtomicU64 = AtomicU64::new(0);
        let failed = |message: String| AttemptError::transient(Fault::CommandFailed, message);
        let token = format!("{}-{}", std::process::id(), CALLS.fetch_add(1, Ordering::Relaxed));
        let mut cmd = tokio::process::Command::new(&self.argv[0]);
        cmd.args(&self.argv[1..])
            .envs(self.env.iter().cloned())
            .env(MARKER_VAR, &token)
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            // Its own process group (the relay's, which the command's namespace shares): a timeout
            // kills it whole.
            .process_group(0)
            .kill_on_drop(true);
        let setup = |e: std::io::Error| {
            AttemptError::Fatal(LlmError::Setup(format!(
                "cannot run {:?} (llm.command.argv): {e}; check the program name and PATH",
                self.argv[0]
            )))
        };
        let report = sys::contain(&mut cmd, self.namespace).map_err(setup)?;
        let mut child = cmd.spawn().map_err(setup)?;
        let contained = sys::reported(&report).unwrap_or(Containment::ProcessGroup);
        // Declared after `child`, so dropped before it: the group is killed while its leader is not
        // yet reaped (its id cannot have been reused).
        let mut group =
            Guard { pgid: child.id(), marker: (!contained.is_namespace()).then(|| format!("{MARKER_VAR}={token}")) };
        let body = serde_json::json!({
            "key": request.key,
            "messages": request.messages,
            "model": request.model,
            "temperature": request.temperature,
            "operator": request.label,
        });
        let mut stdin = child.stdin.take().expect("piped");
        let input = serde_json::to_vec(&body).expect("request serialises");
        // A program that does not read its input must not block us: write, then close.
        let writer = tokio::spawn(async move {
            let _ = stdin.write_all(&input).await;
        });
        let stdout = child.stdout.take().expect("piped");
        let stderr = child.stderr.take().expect("piped");
        let limit = self.max_response_bytes;
        let run = async {
            let (stdout, stderr) = tokio::try_join!(
                async {
                    // At most one byte past the limit is ever read: enough to know it is over.
                    let mut bytes = Vec::new();
                    let mut reader = stdout.take(limit as u64 + 1);
                    reader.read_to_end(&mut bytes).await.map_err(Stop::Read)?;
                    if bytes.len() > limit {
                        // Killed while its output pipe is still open: closing the pipe first would
                        // let the program go on after a SIGPIPE (and its shell run what follows).
                        group.kill();
                        drop(reader);
                        return Err(Stop::TooLarge);
                    }
                    Ok(bytes)
                },
                async { Ok(read_tail(stderr, STDERR_TAIL_BYTES).await) },
            )?;
            let status = child.wait().await.map_err(Stop::Read)?;
            Ok::<_, Stop>((stdout, stderr, status))
        };
        let outcome = tokio::time::timeout(self.timeout, run).await;
        writer.abort();
        if outcome.as_ref().is_ok_and(|o| o.is_ok()) {
            // Reaped: its id may be reused from now on (and in a namespace, all it started is gone).
            group.pgid = None;
        }
        group.end().await;
        let (stdout, stderr, status) = match outcome {
            Ok(Ok(done)) => done,
            Ok(Err(Stop::Read(e))) => return Err(failed(format!("reading the command's output: {e}"))),
            Ok(Err(Stop::TooLarge)) => {
                return Err(AttemptError::transient(
                    Fault::TooLarge,
                    format!(
                        "the command printed more than {limit} bytes (llm.max_response_bytes); it was stopped there"
                    ),
                ));
            }
            Err(_) => {
                return Err(AttemptError::transient(
                    Fault::Timeout,
                    format!(
                        "the command gave no answer within {:.0} s (llm.request_timeout_s)",
                        self.timeout.as_secs_f64()
                    ),
                ));
            }
        };
        let stderr = String::from_utf8_lossy(&stderr);
        let stderr: String = stderr.chars().rev().take(2000).collect::<Vec<_>>().into_iter().rev().collect();
        if !status.success() {
            return Err(failed(format!("the command exited with {status}; its stderr: {}", stderr.trim())));
        }
        let text = String::from_utf8_lossy(&stdout).into_owned();
        if text.trim().is_empty() {
            return Err(failed(format!("the command printed nothing; its stderr: {}", stderr.trim())));
        }
        // A command reports no usage: the layers estimate its tokens.
        Ok(Reply {
            content: text,
            refusal: None,
            finish_reason: None,
            outcome: Outcome::Answer,
            usage: None,
            hidden_chars: 0,
        })
    }
}

/// How much of a command's stderr is kept (its end: where the error usually is).
const STDERR_TAIL_BYTES: usize = 8 << 10;

/// Why reading a command's answer stopped early.
enum Stop {
    Read(std::io::Error),
    TooLarge,
}

/// Reads `reader` to its end, keeping only its last `keep` bytes (memory stays under `2 × keep`).
async fn read_tail(mut reader: impl AsyncRead + Unpin, keep: usize) -> Vec<u8> {
    let mut tail = Vec::new();
    let mut chunk = [0u8; 8 << 10];
    // A read error ends the tail like an end of file: stderr only explains, it decides nothing.
    while let Ok(n @ 1..) = reader.read(&mut chunk).await {
        tail.extend_from_slice(&chunk[..n]);
        if tail.len() > 2 * keep {
            tail.drain(..tail.len() - keep);
        }
    }
    if tail.len() > keep {
        tail.drain(..tail.len() - keep);
    }
    tail
}

/// The end of a call's processes: SIGKILL to its process group unless its leader was reaped first
/// (a timeout, an answer over the limit, a cancelled call), then, without a namespace, the sweep of
/// what carries the call's marker. Done by [`Guard::end`], or when dropped (a cancelled call).
struct Guard {
    pgid: Option<u32>,
    /// `MARKER_VAR=token`, when the call has no namespace to end its descendants.
    marker: Option<String>,
}

impl Guard {
    fn kill(&self) {
        if let Some(pgid) = self.pgid {
            sys::kill_group(pgid);
        }
    }

    async fn end(&mut self) {
        self.kill();
        self.pgid = None;
        if let Some(marker) = self.marker.take() {
            let _ = tokio::task::spawn_blocking(move || sys::kill_marked(&marker)).await;
        }
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        self.kill();
        if let Some(marker) = self.marker.take() {
            match tokio::runtime::Handle::try_current() {
                Ok(runtime) => drop(runtime.spawn_blocking(move || sys::kill_marked(&marker))),
                Err(_) => drop(sys::kill_marked(&marker)),
            }
        }
    }
}

impl LlmClient for CommandClient {
    async fn chat(&self, request: ChatRequest) -> Result<ChatResponse, LlmError> {
        self.layers.call(&request, |_| self.attempt(&request)).await
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;
    use std::time::Instant;

    use super::*;
    use crate::{CommandOptions, Message};

    fn client(script: &str, max_response_bytes: usize) -> CommandClient {
        client_with_timeout(script, max_response_bytes, 60.0)
    }

    fn client_with_timeout(script: &str, max_response_bytes: usize, request_timeout_s: f64) -> CommandClient {
        let options = ClientOptions {
            max_retries: 0,
            request_timeout_s,
            max_response_bytes,
            command: Some(CommandOptions {
                argv: vec!["sh".into(), "-c".into(), script.into()],
                env: Default::default(),
            }),
            ..ClientOptions::default()
        };
        CommandClient::new(&options, Arc::new(CostMeter::new(0.0, 0.0, None))).unwrap()
    }

    fn request() -> ChatRequest {
        ChatRequest {
            key: String::new(),
            label: "mutation".into(),
            model: "m".into(),
            temperature: 1.0,
            messages: vec![Message::user("x")],
        }
    }

    /// Whether `pid` is a live (not zombie) process.
    fn alive(pid: u32) -> bool {
        std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .ok()
            .and_then(|s| s.rfind(')').map(|i| !s[i + 2..].starts_with('Z')))
            .unwrap_or(false)
    }

    /// A shell that writes its host pid to `path` (`$$` and `$!` are the namespace's own: the
    /// shell reads its host pid from the host's /proc), then becomes `sleep 1000`.
    fn sleeper(path: &Path) -> String {
        format!("sh -c 'read pid rest < /proc/self/stat; echo $pid > {}; exec sleep 1000'", path.display())
    }

    fn wait_for_pid_file(path: &Path) -> u32 {
        for _ in 0..100 {
            if let Some(pid) = std::fs::read_to_string(path).ok().and_then(|s| s.trim().parse().ok()) {
                return pid;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!("{} was never written", path.display());
    }

    /// Whether the process whose pid is in `pid_file` is still alive a second after the call; it is
    /// killed if so, so that a failing test leaves nothing behind.
    fn survives(pid_file: &Path) -> bool {
        let pid = wait_for_pid_file(pid_file);
        for _ in 0..50 {
            if !alive(pid) {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        // SAFETY: kill(2) takes no pointers.
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
        true
    }

    #[tokio::test]
    async fn a_timeout_kills_the_whole_process_group() {
        let dir = tempfile::tempdir().unwrap();
        let pid_file = dir.path().join("pid");
        let script = format!("{} >/dev/null 2>&1 & sleep 1000", sleeper(&pid_file));
        let err = client_with_timeout(&script, 1 << 20, 0.5).chat(request()).await.unwrap_err();
        assert!(matches!(&err, LlmError::Exhausted { spent, .. } if spent.faults == [Fault::Timeout]), "{err:?}");
        assert!(!survives(&pid_file), "the command's background job outlived the timeout");
    }

    /// This machine allows a PID namespace per call (if this fails, the host forbids both `unshare`
    /// of a PID namespace and unprivileged user namespaces: the fallback applies, see `sys.rs`), and
    /// in it the command is PID 1, its exit status its own.
    #[tokio::test]
    async fn each_call_is_pid_1_of_its_own_namespace() {
        let containment = CommandClient::containment().await;
        assert!(containment.is_namespace(), "{containment:?}: {containment}");
        let answer = client("cat >/dev/null; echo \"pid $$\"", 1 << 20).chat(request()).await.unwrap();
        assert_eq!(answer.content.trim(), "pid 1");
        let err = client("cat >/dev/null; echo gone >&2; exit 7", 1 << 20).chat(request()).await.unwrap_err();
        assert!(err.to_string().contains("exit status: 7") && err.to_string().contains("gone"), "{err}");
        // A program that cannot be run is still named as such (its exec fails inside the namespace).
        let options = ClientOptions {
            command: Some(CommandOptions { argv: vec!["no-such-program-xyz".into()], env: Default::default() }),
            ..ClientOptions::default()
        };
        let err = CommandClient::new(&options, Arc::new(CostMeter::new(0.0, 0.0, None))).unwrap().chat(request()).await;
        assert!(matches!(&err, Err(LlmError::Setup(m)) if m.contains("no-such-program-xyz")), "{err:?}");
    }

    /// Without a namespace (a host that allows none), what the command detached but kept the call's
    /// marker is found and killed when the call ends, by an answer or a timeout.
    #[tokio::test]
    async fn without_a_namespace_what_carries_the_marker_is_swept() {
        let dir = tempfile::tempdir().unwrap();
        let pids = |name: &str| dir.path().join(name);
        let detach = format!(
            "setsid {} </dev/null >/dev/null 2>&1 &\n( {} </dev/null >/dev/null 2>&1 & )\n",
            sleeper(&pids("a")),
            sleeper(&pids("b"))
        );
        let answered = format!("{detach}cat >/dev/null; sleep 0.3; echo done");
        let answer = client(&answered, 1 << 20).without_namespace().chat(request()).await.unwrap();
        assert_eq!(answer.content.trim(), "done");
        assert!(!survives(&pids("a")) && !survives(&pids("b")), "a detached process outlived the answer");
        std::fs::remove_file(pids("a")).unwrap();
        std::fs::remove_file(pids("b")).unwrap();
        let hung = format!("{detach}cat >/dev/null; sleep 1000");
        let err = client_with_timeout(&hung, 1 << 20, 1.0).without_namespace().chat(request()).await.unwrap_err();
        assert!(matches!(&err, LlmError::Exhausted { spent, .. } if spent.faults == [Fault::Timeout]), "{err:?}");
        assert!(!survives(&pids("a")) && !survives(&pids("b")), "a detached process outlived the timeout");
    }

    #[tokio::test]
    async fn only_the_end_of_a_flood_on_stderr_is_kept() {
        let script = "head -c 50000000 /dev/zero | tr '\\0' e >&2; echo last words >&2; exit 3";
        let started = Instant::now();
        let err = client(script, 1 << 20).chat(request()).await.unwrap_err();
        let LlmError::Exhausted { spent, last } = &err else { panic!("{err:?}") };
        assert_eq!(spent.faults, [Fault::CommandFailed]);
        assert!(last.contains("exit status: 3") && last.ends_with("last words"), "{last:.300}");
        assert!(last.len() < 2200, "{}", last.len());
        assert!(started.elapsed() < Duration::from_secs(20));
    }

    #[tokio::test]
    async fn a_flood_of_output_is_cut_at_the_limit_and_its_process_group_killed() {
        let dir = tempfile::tempdir().unwrap();
        let (pid_file, done) = (dir.path().join("pid"), dir.path().join("done"));
        // 200 MB against a 1 MiB limit, with a background job that would outlive the program.
        let script =
            format!("{} >/dev/null 2>&1 & head -c 200000000 /dev/zero; touch {}", sleeper(&pid_file), done.display());
        let started = Instant::now();
        let err = client(&script, 1 << 20).chat(request()).await.unwrap_err();
        let elapsed = started.elapsed();
        assert!(!survives(&pid_file), "the command's background job outlived the call");
        assert!(!done.exists(), "the command printed all of its output: it was read past the limit");
        match &err {
            LlmError::Exhausted { spent, last } => {
                assert_eq!(spent.faults, [Fault::TooLarge]);
                assert!(last.contains("1048576") && last.contains("llm.max_response_bytes"), "{last}");
            }
            other => panic!("{other:?}"),
        }
        assert!(elapsed < Duration::from_secs(10), "{elapsed:?}");
    }
}
