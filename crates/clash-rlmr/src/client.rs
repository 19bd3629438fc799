//! A client for any OpenAI-compatible chat-completions server (vLLM, SGLang, llama.cpp's
//! server, Ollama, hosted APIs): images as base64 data URLs, timeout, retries with
//! exponential backoff on 429 / 5xx / transport errors, a bound on requests in flight, the API
//! key read from an environment variable (never logged), optional streaming (server-sent
//! events), and a response cache keyed by the request's content hash.

use base64::Engine;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClientConfig {
    /// Base URL up to `/v1` (e.g. `http://localhost:8000/v1`).
    pub base_url: String,
    pub model: String,
    pub temperature: f64,
    pub max_tokens: usize,
    pub timeout_s: f64,
    /// Retries after the first try (429, 5xx, transport errors).
    pub retries: usize,
    pub backoff_s: f64,
    pub max_in_flight: usize,
    /// Name of the environment variable holding the API key (sent as a Bearer token).
    pub api_key_env: String,
    /// Send the panoramic image (off for text-only models).
    pub images: bool,
    pub stream: bool,
    /// Folder of cached answers (`<sha256>.json`); `None` for no cache.
    pub cache_dir: Option<PathBuf>,
    /// Answer only from the cache; a miss is an error (replays without a server).
    pub cache_only: bool,
}

impl Default for ClientConfig {
    fn default() -> Self {
        Self {
            base_url: "http://localhost:8000/v1".into(),
            model: "Qwen2-VL-72B-Instruct".into(),
            temperature: 0.0,
            max_tokens: 1024,
            timeout_s: 120.0,
            retries: 3,
            backoff_s: 0.5,
            max_in_flight: 4,
            api_key_env: "OPENAI_API_KEY".into(),
            images: true,
            stream: false,
            cache_dir: None,
            cache_only: false,
        }
    }
}

/// What went wrong with a request; the agent falls back to RSMP's choice on any of them.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum RequestFailure {
    Timeout,
    Http(u16),
    Transport(String),
    BadBody(String),
    CacheMiss,
}

impl std::fmt::Display for RequestFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RequestFailure::Timeout => write!(f, "timeout"),
            RequestFailure::Http(c) => write!(f, "HTTP {c}"),
            RequestFailure::Transport(e) => write!(f, "transport: {e}"),
            RequestFailure::BadBody(e) => write!(f, "unreadable response: {e}"),
            RequestFailure::CacheMiss => write!(f, "not in the cache (cache-only replay)"),
        }
    }
}

/// A request: system text, user text, optional PNG.
#[derive(Debug, Clone, PartialEq)]
pub struct ChatRequest {
    pub system: String,
    pub user: String,
    pub png: Option<Vec<u8>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChatResponse {
    pub text: String,
    pub request_hash: String,
    pub cached: bool,
    pub attempts: usize,
    /// The answer ran past `max_tokens` (the server ignored it) and was cut to the bound.
    #[serde(default)]
    pub truncated: bool,
}

/// Bytes of answer kept per allowed token: a server that ignores `max_tokens` gets its answer
/// cut at `max_tokens × MAX_BYTES_PER_TOKEN` (16: above the longest BPE pieces of English
/// text and of 3-byte UTF-8 scripts), which is counted as truncated.
pub const MAX_BYTES_PER_TOKEN: usize = 16;

/// `text` cut to at most `max_bytes` on a character boundary; whether it was cut.
pub fn truncate_to(text: &mut String, max_bytes: usize) -> bool {
    if text.len() <= max_bytes {
        return false;
    }
    let mut end = max_bytes;
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    text.truncate(end);
    true
}

/// Counting semaphore for the in-flight bound.
#[derive(Debug)]
struct Slots {
    free: Mutex<usize>,
    cv: Condvar,
}

#[derive(Debug, Clone)]
pub struct ChatClient {
    pub config: ClientConfig,
    agent: ureq::Agent,
    slots: Arc<Slots>,
}

impl ChatClient {
    pub fn new(config: ClientConfig) -> Self {
        // The command line range-checks --rlmr-timeout; a library caller's value that no
        // `Duration` holds (NaN, ≤ 0, inf) is clamped into [1 ms, 1 day] with a warning
        // instead of panicking.
        let timeout = Duration::try_from_secs_f64(config.timeout_s)
            .ok()
            .filter(|d| !d.is_zero())
            .unwrap_or_else(|| {
                tracing::warn!(
                    "RLMR client: timeout {} s is not a duration; using 1 day",
                    config.timeout_s
                );
                Duration::from_secs(86_400)
            })
            .clamp(Duration::from_millis(1), Duration::from_secs(86_400));
        let agent = ureq::AgentBuilder::new().timeout(timeout).build();
        let slots = Arc::new(Slots {
            free: Mutex::new(config.max_in_flight.max(1)),
            cv: Condvar::new(),
        });
        Self {
            config,
            agent,
            slots,
        }
    }

    /// The JSON body sent to `/chat/completions`.
    pub fn body(&self, r: &ChatRequest) -> serde_json::Value {
        let c = &self.config;
        let mut user_content = vec![serde_json::json!({"type": "text", "text": r.user})];
        if let (true, Some(png)) = (c.images, &r.png) {
            let b64 = base64::engine::general_purpose::STANDARD.encode(png);
            user_content.push(serde_json::json!({
                "type": "image_url",
                "image_url": {"url": format!("data:image/png;base64,{b64}")}
            }));
        }
        let user = if user_content.len() == 1 {
            serde_json::json!({"role": "user", "content": r.user})
        } else {
            serde_json::json!({"role": "user", "content": user_content})
        };
        serde_json::json!({
            "model": c.model,
            "messages": [{"role": "system", "content": r.system}, user],
            "temperature": c.temperature,
            "max_tokens": c.max_tokens,
            "stream": c.stream,
        })
    }

    /// Content hash of a request body (what the cache is keyed by).
    pub fn hash(body: &serde_json::Value) -> String {
        let mut h = Sha256::new();
        h.update(body.to_string().as_bytes());
        h.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    fn cache_path(&self, hash: &str) -> Option<PathBuf> {
        self.config
            .cache_dir
            .as_ref()
            .map(|d| d.join(format!("{hash}.json")))
    }

    fn acquire(&self) {
        let mut free = self.slots.free.lock().unwrap_or_else(|e| e.into_inner());
        while *free == 0 {
            free = self.slots.cv.wait(free).unwrap_or_else(|e| e.into_inner());
        }
        *free -= 1;
    }

    fn release(&self) {
        let mut free = self.slots.free.lock().unwrap_or_else(|e| e.into_inner());
        *free += 1;
        self.slots.cv.notify_one();
    }

    /// Send (or replay from the cache) one request.
    pub fn chat(&self, r: &ChatRequest) -> Result<ChatResponse, RequestFailure> {
        let body = self.body(r);
        // The cache key leaves out `stream`: a streamed and a plain answer are the same.
        let mut key_body = body.clone();
        if let Some(o) = key_body.as_object_mut() {
            o.remove("stream");
        }
        let hash = Self::hash(&key_body);
        if let Some(p) = self.cache_path(&hash) {
            if let Ok(s) = std::fs::read_to_string(&p) {
                if let Ok(v) = serde_json::from_str::<serde_json::Value>(&s) {
                    if let Some(t) = v.get("text").and_then(|t| t.as_str()) {
                        let mut text = t.to_string();
                        let truncated = truncate_to(&mut text, self.max_answer_bytes());
                        return Ok(ChatResponse {
                            text,
                            request_hash: hash,
                            cached: true,
                            attempts: 0,
                            truncated,
                        });
                    }
                }
            }
        }
        if self.config.cache_only {
            return Err(RequestFailure::CacheMiss);
        }
        self.acquire();
        let out = self.send_with_retries(&body);
        self.release();
        let (mut text, attempts) = out?;
        let truncated = truncate_to(&mut text, self.max_answer_bytes());
        if let Some(p) = self.cache_path(&hash) {
            if let Some(d) = p.parent() {
                let _ = std::fs::create_dir_all(d);
            }
            let entry = serde_json::json!({"request": key_body, "text": text});
            // A cache that cannot be written costs a later replay, not this answer.
            if let Err(e) = std::fs::write(&p, entry.to_string()) {
                tracing::warn!("response cache {}: {e}", p.display());
            }
        }
        Ok(ChatResponse {
            text,
            request_hash: hash,
            cached: false,
            attempts,
            truncated,
        })
    }

    /// The most answer bytes kept (`max_tokens × MAX_BYTES_PER_TOKEN`).
    pub fn max_answer_bytes(&self) -> usize {
        self.config
            .max_tokens
            .max(1)
            .saturating_mul(MAX_BYTES_PER_TOKEN)
    }

    fn send_with_retries(
        &self,
        body: &serde_json::Value,
    ) -> Result<(String, usize), RequestFailure> {
        let url = format!(
            "{}/chat/completions",
            self.config.base_url.trim_end_matches('/')
        );
        let key = std::env::var(&self.config.api_key_env).ok();
        let mut last = RequestFailure::Transport("no attempt".into());
        for attempt in 0..=self.config.retries {
            if attempt > 0 {
                let wait = self.config.backoff_s * 2f64.powi(attempt as i32 - 1);
                std::thread::sleep(Duration::from_secs_f64(wait));
            }
            let mut req = self
                .agent
                .post(&url)
                .set("Content-Type", "application/json");
            if let Some(k) = &key {
                req = req.set("Authorization", &format!("Bearer {k}"));
            }
            match req.send_string(&body.to_string()) {
                Ok(resp) => match resp.into_string() {
                    Ok(t) => {
                        return parse_body(&t, self.config.stream).map(|s| (s, attempt + 1));
                    }
                    // The server stalled mid-body: a timeout like any other, so retried.
                    Err(e)
                        if matches!(
                            e.kind(),
                            std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock
                        ) =>
                    {
                        last = RequestFailure::Timeout;
                    }
                    Err(e) => return Err(RequestFailure::BadBody(e.to_string())),
                },
                Err(ureq::Error::Status(code, _)) => {
                    last = RequestFailure::Http(code);
                    if !(code == 429 || code >= 500) {
                        return Err(last);
                    }
                }
                Err(ureq::Error::Transport(t)) => {
                    let msg = t.to_string();
                    last = if msg.to_ascii_lowercase().contains("timed out")
                        || msg.to_ascii_lowercase().contains("timeout")
                    {
                        RequestFailure::Timeout
                    } else {
                        RequestFailure::Transport(msg)
                    };
                }
            }
            tracing::debug!("chat request attempt {} failed: {last}", attempt + 1);
        }
        Err(last)
    }
}

/// The assistant text of a chat-completions response (plain JSON, or server-sent events when
/// streaming: `data: {…delta…}` lines up to `data: [DONE]`).
pub fn parse_body(body: &str, stream: bool) -> Result<String, RequestFailure> {
    // With --rlmr-stream some servers still answer one plain JSON object; take either.
    let looks_sse = body.trim_start().starts_with("data:");
    let looks_json = body.trim_start().starts_with('{');
    if looks_sse || (stream && !looks_json) {
        let mut out = String::new();
        let mut any = false;
        for line in body.lines() {
            let Some(data) = line.trim().strip_prefix("data:") else {
                continue;
            };
            let data = data.trim();
            if data == "[DONE]" {
                break;
            }
            let v: serde_json::Value = serde_json::from_str(data)
                .map_err(|e| RequestFailure::BadBody(format!("event {data:?}: {e}")))?;
            if let Some(t) = v
                .pointer("/choices/0/delta/content")
                .and_then(|t| t.as_str())
            {
                out.push_str(t);
                any = true;
            } else if let Some(t) = v
                .pointer("/choices/0/message/content")
                .and_then(|t| t.as_str())
            {
                out.push_str(t);
                any = true;
            }
        }
        return if any {
            Ok(out)
        } else {
            Err(RequestFailure::BadBody("stream had no content".into()))
        };
    }
    let v: serde_json::Value =
        serde_json::from_str(body).map_err(|e| RequestFailure::BadBody(e.to_string()))?;
    v.pointer("/choices/0/message/content")
        .and_then(|t| t.as_str())
        .map(str::to_string)
        .ok_or_else(|| RequestFailure::BadBody("no choices[0].message.content".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bodies_plain_and_streamed() {
        let plain =
            r#"{"choices":[{"message":{"role":"assistant","content":"{\"decision\": \"g1\"}"}}]}"#;
        assert_eq!(
            parse_body(plain, false).expect("plain"),
            "{\"decision\": \"g1\"}"
        );
        let sse = "data: {\"choices\":[{\"delta\":{\"content\":\"{\\\"deci\"}}]}\n\ndata: {\"choices\":[{\"delta\":{\"content\":\"sion\\\": 1}\"}}]}\n\ndata: [DONE]\n";
        assert_eq!(parse_body(sse, true).expect("sse"), "{\"decision\": 1}");
        assert!(matches!(
            parse_body("<html>", false),
            Err(RequestFailure::BadBody(_))
        ));
        assert!(matches!(
            parse_body("{\"choices\": []}", false),
            Err(RequestFailure::BadBody(_))
        ));
    }

    #[test]
    fn images_go_as_data_urls_and_the_hash_ignores_streaming() {
        let mut c = ClientConfig::default();
        let client = ChatClient::new(c.clone());
        let r = ChatRequest {
            system: "s".into(),
            user: "u".into(),
            png: Some(vec![137, 80, 78, 71]),
        };
        let b = client.body(&r);
        let url = b
            .pointer("/messages/1/content/1/image_url/url")
            .and_then(|u| u.as_str())
            .expect("url");
        assert!(url.starts_with("data:image/png;base64,iVBORw"), "{url}");
        c.images = false;
        let b2 = ChatClient::new(c).body(&r);
        assert_eq!(
            b2.pointer("/messages/1/content").and_then(|u| u.as_str()),
            Some("u")
        );
        assert_ne!(ChatClient::hash(&b), ChatClient::hash(&b2));
    }

    #[test]
    fn a_plain_answer_to_a_streamed_request_is_read() {
        let plain = r#"{"choices":[{"message":{"content":"{\"decision\": \"g1\"}"}}]}"#;
        assert_eq!(
            parse_body(plain, true).expect("plain JSON with --rlmr-stream"),
            "{\"decision\": \"g1\"}"
        );
        assert!(parse_body("neither", true).is_err());
    }

    #[test]
    fn answers_are_cut_on_a_character_boundary() {
        let mut t = "ééé".to_string(); // 6 bytes
        assert!(truncate_to(&mut t, 3));
        assert_eq!(t, "é");
        let mut t = "abc".to_string();
        assert!(!truncate_to(&mut t, 3));
        let c = ChatClient::new(ClientConfig {
            max_tokens: 4,
            ..Default::default()
        });
        assert_eq!(c.max_answer_bytes(), 4 * MAX_BYTES_PER_TOKEN);
    }
}
