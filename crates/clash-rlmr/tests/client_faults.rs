//! The chat client against a misbehaving local server: a body that stalls mid-read is a
//! timeout and is retried; an answer far past `max_tokens` is cut and flagged; a plain JSON
//! answer to a streamed request is read.

use clash_rlmr::client::{ChatClient, ChatRequest, ClientConfig, MAX_BYTES_PER_TOKEN};
use std::io::{BufRead, BufReader, Read, Write};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

fn chat_json(text: &str) -> String {
    serde_json::json!({"choices": [{"message": {"role": "assistant", "content": text}}]})
        .to_string()
}

/// A server answering the k-th request with `script[k]` (the last one repeats): `stall` sends
/// the headers and half the body, then waits 3 s; `huge` answers 200 kB; `plain` answers.
fn server(script: Vec<&'static str>) -> (String, Arc<AtomicUsize>) {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = listener.local_addr().expect("addr");
    let count = Arc::new(AtomicUsize::new(0));
    let seen = count.clone();
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let k = seen.fetch_add(1, Ordering::SeqCst);
            let what = script[k.min(script.len() - 1)];
            std::thread::spawn(move || {
                let mut reader = BufReader::new(stream.try_clone().expect("clone"));
                let mut len = 0usize;
                loop {
                    let mut line = String::new();
                    if reader.read_line(&mut line).unwrap_or(0) == 0 {
                        break;
                    }
                    if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
                        len = v.trim().parse().unwrap_or(0);
                    }
                    if line == "\r\n" {
                        break;
                    }
                }
                let mut body = vec![0u8; len];
                let _ = reader.read_exact(&mut body);
                let content = match what {
                    "huge" => chat_json(&format!(
                        "{{\"decision\": \"g1\", \"confidence\": 0.9}} {}",
                        "blah ".repeat(40_000)
                    )),
                    _ => chat_json("{\"decision\": \"g1\", \"confidence\": 0.9}"),
                };
                let head = format!(
                    "HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                    content.len()
                );
                let _ = stream.write_all(head.as_bytes());
                if what == "stall" {
                    let _ = stream.write_all(&content.as_bytes()[..content.len() / 2]);
                    let _ = stream.flush();
                    std::thread::sleep(std::time::Duration::from_secs(3));
                    return;
                }
                let _ = stream.write_all(content.as_bytes());
            });
        }
    });
    (format!("http://{addr}/v1"), count)
}

fn request() -> ChatRequest {
    ChatRequest {
        system: "s".into(),
        user: "u".into(),
        png: None,
    }
}

fn client(url: String, f: impl FnOnce(&mut ClientConfig)) -> ChatClient {
    let mut c = ClientConfig {
        base_url: url,
        timeout_s: 0.5,
        retries: 2,
        backoff_s: 0.01,
        ..Default::default()
    };
    f(&mut c);
    ChatClient::new(c)
}

#[test]
fn a_body_that_stalls_mid_read_is_a_timeout_and_is_retried() {
    let (url, count) = server(vec!["stall", "plain"]);
    let c = client(url, |_| {});
    let r = c.chat(&request()).expect("the retry answers");
    assert_eq!(r.attempts, 2, "{r:?}");
    assert_eq!(count.load(Ordering::SeqCst), 2);
    assert!(r.text.contains("g1"));
}

#[test]
fn an_answer_past_max_tokens_is_cut_and_flagged() {
    let (url, _) = server(vec!["huge"]);
    let c = client(url, |c| c.max_tokens = 64);
    let r = c.chat(&request()).expect("answer");
    assert!(r.truncated);
    assert_eq!(r.text.len(), 64 * MAX_BYTES_PER_TOKEN);
    assert!(r.text.starts_with("{\"decision\": \"g1\""));
    let (url, _) = server(vec!["plain"]);
    let r = client(url, |c| c.max_tokens = 64)
        .chat(&request())
        .expect("answer");
    assert!(!r.truncated);
}

#[test]
fn a_plain_json_answer_to_a_streamed_request_is_used() {
    let (url, _) = server(vec!["plain"]);
    let c = client(url, |c| c.stream = true);
    let r = c.chat(&request()).expect("plain answer accepted");
    assert!(r.text.contains("\"decision\": \"g1\""), "{}", r.text);
}
