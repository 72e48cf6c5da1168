//! The LLM grouper against a real HTTP server on 127.0.0.1 that answers
//! like an OpenAI-compatible endpoint, well and badly. Every test asserts
//! what the grouper returns and the requests it sent. Bounded in time:
//! the server gives up after a few seconds without a connection.

use serde_json::{json, Value};
use std::collections::HashMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use swarmpilot_sim::grouping::{Grouper, GroupingSource, HeuristicGrouper};
use swarmpilot_sim::{Scenario, VecEnv};
use swarmpilot_trainer::llm::{LlmConfig, LlmGrouper, LlmMode, ReplyFormat};

/// A request as the server saw it.
#[derive(Clone, Debug)]
struct Seen {
    method: String,
    path: String,
    headers: HashMap<String, String>,
    body: Value,
}

/// What the server does with one request.
enum Act {
    /// Status, extra headers, body, after a delay.
    Reply(u16, Vec<(&'static str, String)>, String, Duration),
    /// Close the connection without answering.
    Drop,
}

fn ok_with(content: &str) -> Act {
    let body = json!({
        "id": "chatcmpl-test", "object": "chat.completion",
        "choices": [{"index": 0, "finish_reason": "stop",
                     "message": {"role": "assistant", "content": content}}]
    });
    Act::Reply(200, vec![], body.to_string(), Duration::ZERO)
}

struct Server {
    base_url: String,
    seen: Arc<Mutex<Vec<Seen>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn read_request(stream: &mut TcpStream) -> Option<Seen> {
    stream.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    let mut r = BufReader::new(stream.try_clone().ok()?);
    let mut line = String::new();
    r.read_line(&mut line).ok()?;
    let mut parts = line.split_whitespace();
    let method = parts.next()?.to_string();
    let path = parts.next()?.to_string();
    let mut headers = HashMap::new();
    loop {
        let mut h = String::new();
        r.read_line(&mut h).ok()?;
        let h = h.trim_end();
        if h.is_empty() {
            break;
        }
        let (k, v) = h.split_once(':')?;
        headers.insert(k.trim().to_ascii_lowercase(), v.trim().to_string());
    }
    let len: usize = headers.get("content-length")?.parse().ok()?;
    let mut body = vec![0u8; len];
    r.read_exact(&mut body).ok()?;
    Some(Seen {
        method,
        path,
        headers,
        body: serde_json::from_slice(&body).ok()?,
    })
}

/// Serves requests with `handler(request index, request)` until dropped
/// (or 20 s without a request).
fn serve(handler: impl Fn(usize, &Seen) -> Act + Send + 'static) -> Server {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    listener.set_nonblocking(true).unwrap();
    let base_url = format!("http://{}/v1", listener.local_addr().unwrap());
    let seen = Arc::new(Mutex::new(Vec::new()));
    let stop = Arc::new(AtomicBool::new(false));
    let (seen2, stop2) = (seen.clone(), stop.clone());
    let thread = std::thread::spawn(move || {
        let mut idle = Instant::now();
        let mut n = 0;
        while !stop2.load(Ordering::SeqCst) && idle.elapsed() < Duration::from_secs(20) {
            let Ok((mut stream, _)) = listener.accept() else {
                std::thread::sleep(Duration::from_millis(2));
                continue;
            };
            idle = Instant::now();
            stream.set_nonblocking(false).unwrap();
            let Some(req) = read_request(&mut stream) else {
                continue;
            };
            let act = handler(n, &req);
            seen2.lock().unwrap().push(req);
            n += 1;
            match act {
                Act::Drop => drop(stream),
                Act::Reply(status, headers, body, delay) => {
                    std::thread::sleep(delay);
                    let mut resp = format!(
                        "HTTP/1.1 {status} X\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n",
                        body.len()
                    );
                    for (k, v) in headers {
                        resp.push_str(&format!("{k}: {v}\r\n"));
                    }
                    resp.push_str("\r\n");
                    resp.push_str(&body);
                    let _ = stream.write_all(resp.as_bytes());
                }
            }
        }
    });
    Server {
        base_url,
        seen,
        stop,
        thread: Some(thread),
    }
}

/// A config for the list-of-groups reply format (most tests below); the
/// per-UAV format's tests set `reply_format` back to the default.
fn cfg(server: &Server, mode: LlmMode, key_env: &str, timeout_s: f64) -> LlmConfig {
    LlmConfig {
        base_url: server.base_url.clone(),
        model: "test-model".into(),
        api_key_env: key_env.into(),
        timeout_s,
        mode,
        reply_format: ReplyFormat::Groups,
        ..LlmConfig::default()
    }
}

fn env(seed: u64) -> VecEnv {
    let sc = Scenario::load("3x8").unwrap();
    let mut e = VecEnv::new(&sc, 1, 1).unwrap();
    e.reset(seed);
    e
}

fn content(req: &Seen, i: usize) -> String {
    req.body["messages"][i]["content"]
        .as_str()
        .unwrap()
        .to_string()
}

#[test]
fn valid_reply_and_the_request_it_answers() {
    std::env::set_var("SWP_TEST_KEY_VALID", "sk-test-123");
    let s = serve(|_, _| ok_with(r#"{"groups": [[0, 2], [1]]}"#));
    let mut g = LlmGrouper::new(cfg(&s, LlmMode::JsonObject, "SWP_TEST_KEY_VALID", 5.0)).unwrap();
    let e = env(1);
    let grouping = g.group(&e.view(0).swarm());
    assert_eq!(grouping.groups(), vec![vec![0, 2], vec![1]]);
    assert_eq!(g.last_outcome().source, GroupingSource::Llm);
    let seen = s.seen.lock().unwrap().clone();
    assert_eq!(seen.len(), 1);
    let r = &seen[0];
    assert_eq!(r.method, "POST");
    assert_eq!(r.path, "/v1/chat/completions");
    assert_eq!(r.headers["authorization"], "Bearer sk-test-123");
    assert_eq!(r.body["model"], "test-model");
    assert_eq!(r.body["response_format"], json!({"type": "json_object"}));
    let prompt = content(r, 1);
    assert!(
        prompt.contains("JSON"),
        "json_object mode needs the word JSON"
    );
    for j in 0..3 {
        assert!(prompt.contains(&format!("UAV {j}:")), "agent {j} missing");
    }
    // The key is never part of what the grouper can print.
    assert!(!format!("{g:?}").contains("sk-test-123"));
}

#[test]
fn fenced_json_without_response_format_and_no_key() {
    let s = serve(|_, _| ok_with("```json\n{\"groups\": [[1], [0, 2]]}\n```"));
    let mut g = LlmGrouper::new(cfg(&s, LlmMode::None, "SWP_TEST_KEY_UNSET", 5.0)).unwrap();
    let grouping = g.group(&env(2).view(0).swarm());
    assert_eq!(
        grouping.groups(),
        vec![vec![0, 2], vec![1]],
        "renumbered by lowest id"
    );
    assert_eq!(g.last_outcome().source, GroupingSource::Llm);
    let r = s.seen.lock().unwrap()[0].clone();
    assert!(r.body.get("response_format").is_none());
    assert!(!r.headers.contains_key("authorization"));
}

#[test]
fn schema_modes_send_the_bounded_schema() {
    for (mode, pointer) in [
        (LlmMode::JsonSchema, "/response_format/json_schema/schema"),
        (LlmMode::JsonObjectSchema, "/response_format/schema"),
    ] {
        let s = serve(|_, _| ok_with(r#"{"groups": [[0, 1, 2]]}"#));
        let mut g = LlmGrouper::new(cfg(&s, mode, "SWP_TEST_KEY_UNSET", 5.0)).unwrap();
        g.group(&env(3).view(0).swarm());
        let r = s.seen.lock().unwrap()[0].clone();
        let schema = r
            .body
            .pointer(pointer)
            .unwrap_or_else(|| panic!("{mode:?}: {}", r.body));
        assert_eq!(schema["properties"]["groups"]["maxItems"], 3);
        assert_eq!(
            schema["properties"]["groups"]["items"]["items"]["enum"],
            json!([0, 1, 2])
        );
    }
}

#[test]
fn a_duplicate_agent_is_retried_once_with_the_error() {
    let s = serve(|i, _| {
        if i == 0 {
            ok_with(r#"{"groups": [[0, 1], [1, 2]]}"#)
        } else {
            ok_with(r#"{"groups": [[0], [1, 2]]}"#)
        }
    });
    let mut g = LlmGrouper::new(cfg(&s, LlmMode::JsonObject, "SWP_TEST_KEY_UNSET", 5.0)).unwrap();
    let grouping = g.group(&env(4).view(0).swarm());
    assert_eq!(grouping.groups(), vec![vec![0], vec![1, 2]]);
    let o = g.last_outcome();
    assert_eq!(o.source, GroupingSource::LlmRetry);
    assert!(o.error.unwrap().contains("more than once"));
    let seen = s.seen.lock().unwrap().clone();
    assert_eq!(seen.len(), 2);
    let msgs = seen[1].body["messages"].as_array().unwrap();
    assert_eq!(
        msgs.len(),
        4,
        "system, prompt, the bad reply, the correction"
    );
    assert_eq!(msgs[2]["role"], "assistant");
    assert!(content(&seen[1], 3).contains("UAV 1 appears more than once"));
}

#[test]
fn a_missing_agent_twice_falls_back_to_the_heuristic() {
    let s = serve(|_, _| ok_with(r#"{"groups": [[0], [1]]}"#));
    let mut g = LlmGrouper::new(cfg(&s, LlmMode::JsonObject, "SWP_TEST_KEY_UNSET", 5.0)).unwrap();
    let e = env(5);
    let grouping = g.group(&e.view(0).swarm());
    assert_eq!(grouping, HeuristicGrouper.group(&e.view(0).swarm()));
    let o = g.last_outcome();
    assert_eq!(o.source, GroupingSource::Fallback);
    assert!(o.error.unwrap().contains("UAV 2 is in no group"));
    assert_eq!(s.seen.lock().unwrap().len(), 2);
}

#[test]
fn malformed_json_is_retried() {
    let s = serve(|i, _| {
        if i == 0 {
            ok_with("{\"groups\": [[0, 1], [2]")
        } else {
            ok_with(r#"{"groups": [[0, 1], [2]]}"#)
        }
    });
    let mut g = LlmGrouper::new(cfg(&s, LlmMode::None, "SWP_TEST_KEY_UNSET", 5.0)).unwrap();
    g.group(&env(6).view(0).swarm());
    let o = g.last_outcome();
    assert_eq!(o.source, GroupingSource::LlmRetry);
    assert!(o.error.unwrap().contains("malformed"));
}

#[test]
fn http_errors_fall_back_without_retrying() {
    for (status, needle) in [(401u16, "HTTP 401"), (500, "HTTP 500")] {
        let s = serve(move |_, _| {
            Act::Reply(
                status,
                vec![],
                r#"{"error": "nope"}"#.into(),
                Duration::ZERO,
            )
        });
        let mut g =
            LlmGrouper::new(cfg(&s, LlmMode::JsonObject, "SWP_TEST_KEY_UNSET", 5.0)).unwrap();
        let e = env(7);
        assert_eq!(
            g.group(&e.view(0).swarm()),
            HeuristicGrouper.group(&e.view(0).swarm())
        );
        let o = g.last_outcome();
        assert_eq!(o.source, GroupingSource::Fallback);
        assert!(o.error.as_deref().unwrap().contains(needle), "{o:?}");
        // The key's variable was unset: the error says so (never a key).
        assert!(
            o.error
                .as_deref()
                .unwrap()
                .contains("SWP_TEST_KEY_UNSET is unset"),
            "{o:?}"
        );
        assert_eq!(s.seen.lock().unwrap().len(), 1, "{status}: no retry");
    }
}

fn per_uav(server: &Server, mode: LlmMode) -> LlmConfig {
    LlmConfig {
        reply_format: ReplyFormat::PerUav,
        ..cfg(server, mode, "SWP_TEST_KEY_UNSET", 5.0)
    }
}

#[test]
fn per_uav_labels_are_a_partition_by_construction() {
    let s = serve(|_, _| ok_with(r#"{"uav_0": 1, "uav_1": 0, "uav_2": 1}"#));
    let mut g = LlmGrouper::new(per_uav(&s, LlmMode::JsonSchema)).unwrap();
    let e = env(2);
    let grouping = g.group(&e.view(0).swarm());
    assert_eq!(g.last_outcome().source, GroupingSource::Llm);
    // Labels 1 and 0: the groups by ascending label, numbered canonically.
    assert_eq!(grouping.groups(), vec![vec![0, 2], vec![1]]);
    let seen = s.seen.lock().unwrap();
    let schema = &seen[0].body["response_format"]["json_schema"]["schema"];
    assert_eq!(schema["required"], json!(["uav_0", "uav_1", "uav_2"]));
    assert_eq!(
        schema["properties"]["uav_1"],
        json!({"type": "integer", "minimum": 0, "maximum": 2})
    );
    assert_eq!(schema["additionalProperties"], false);
    // The prompt shows the per-UAV form.
    assert!(content(&seen[0], 1).contains(r#"{"uav_0": 0, "uav_1": 0, "uav_2": 1}"#));
}

#[test]
fn a_per_uav_reply_out_of_range_or_short_is_retried() {
    let s = serve(|i, _| {
        if i == 0 {
            ok_with(r#"{"uav_0": 0, "uav_1": 7}"#)
        } else {
            ok_with(r#"{"uav_0": 0, "uav_1": 0, "uav_2": 1}"#)
        }
    });
    let mut g = LlmGrouper::new(per_uav(&s, LlmMode::JsonObject)).unwrap();
    let e = env(3);
    g.group(&e.view(0).swarm());
    let o = g.last_outcome();
    assert_eq!(o.source, GroupingSource::LlmRetry);
    assert!(
        o.error.as_deref().unwrap().contains("UAV 1 has label 7"),
        "{o:?}"
    );
    let seen = s.seen.lock().unwrap();
    assert!(content(&seen[1], 3).contains("uav_0 to uav_2 needs one group label from 0 to 2"));
}

#[test]
fn show_prompt_prints_what_would_be_sent_and_sends_nothing() {
    let s = serve(|_, _| ok_with(r#"{"uav_0": 0, "uav_1": 0, "uav_2": 1}"#));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_swarmpilot"))
        .args([
            "group",
            "--scenario",
            "3x8",
            "--grouper",
            "llm",
            "--show-prompt",
            "--json",
        ])
        .args([
            "--llm-base-url",
            &s.base_url,
            "--llm-api-key-env",
            "SWP_TEST_KEY_UNSET",
        ])
        .args(["--llm-mode", "json_schema"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["prompt"].as_str().unwrap().contains("uav_0"));
    assert_eq!(
        v["request"]["response_format"]["json_schema"]["schema"]["required"][0],
        "uav_0"
    );
    assert_eq!(
        v["api_key"],
        "SWP_TEST_KEY_UNSET is unset: requests go without a key"
    );
    std::thread::sleep(Duration::from_millis(200));
    assert!(s.seen.lock().unwrap().is_empty(), "nothing was sent");
}

#[test]
fn rate_limits_honour_retry_after_within_the_timeout() {
    let s = serve(|i, _| {
        if i == 0 {
            Act::Reply(
                429,
                vec![("Retry-After", "1".into())],
                "{}".into(),
                Duration::ZERO,
            )
        } else {
            ok_with(r#"{"groups": [[0, 1, 2]]}"#)
        }
    });
    let mut g = LlmGrouper::new(cfg(&s, LlmMode::JsonObject, "SWP_TEST_KEY_UNSET", 5.0)).unwrap();
    let t0 = Instant::now();
    g.group(&env(8).view(0).swarm());
    assert!(t0.elapsed() >= Duration::from_millis(950));
    assert_eq!(g.last_outcome().source, GroupingSource::Llm);
    assert_eq!(s.seen.lock().unwrap().len(), 2);
    // A wait longer than the timeout is not waited out.
    let s = serve(|_, _| {
        Act::Reply(
            429,
            vec![("Retry-After", "120".into())],
            "{}".into(),
            Duration::ZERO,
        )
    });
    let mut g = LlmGrouper::new(cfg(&s, LlmMode::JsonObject, "SWP_TEST_KEY_UNSET", 2.0)).unwrap();
    let t0 = Instant::now();
    g.group(&env(8).view(0).swarm());
    assert!(t0.elapsed() < Duration::from_secs(2));
    let o = g.last_outcome();
    assert_eq!(o.source, GroupingSource::Fallback);
    assert!(o.error.unwrap().contains("429"));
}

#[test]
fn a_slow_reply_times_out_and_a_dropped_connection_falls_back() {
    let s = serve(|_, _| Act::Reply(200, vec![], "{}".into(), Duration::from_secs(3)));
    let mut g = LlmGrouper::new(cfg(&s, LlmMode::JsonObject, "SWP_TEST_KEY_UNSET", 0.5)).unwrap();
    let t0 = Instant::now();
    g.group(&env(9).view(0).swarm());
    assert!(t0.elapsed() < Duration::from_secs(2), "{:?}", t0.elapsed());
    let o = g.last_outcome();
    assert_eq!(o.source, GroupingSource::Fallback);
    assert!(o.error.unwrap().contains("timed out"));

    let s = serve(|_, _| Act::Drop);
    let mut g = LlmGrouper::new(cfg(&s, LlmMode::JsonObject, "SWP_TEST_KEY_UNSET", 5.0)).unwrap();
    g.group(&env(9).view(0).swarm());
    let o = g.last_outcome();
    assert_eq!(o.source, GroupingSource::Fallback);
    assert!(
        o.error.unwrap().contains("connection"),
        "dropped connection"
    );
}

#[test]
fn repeated_states_come_from_the_cache_which_persists() {
    let s = serve(|_, _| ok_with(r#"{"groups": [[0], [1, 2]]}"#));
    let dir = std::env::temp_dir().join(format!("swp-llm-cache-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("cache.json");
    let _ = std::fs::remove_file(&file);
    let c = cfg(&s, LlmMode::JsonObject, "SWP_TEST_KEY_UNSET", 5.0);
    let mut g = LlmGrouper::new(c.clone())
        .unwrap()
        .with_cache_file(&file)
        .unwrap();
    let e = env(10);
    g.group(&e.view(0).swarm());
    assert_eq!(g.last_outcome().source, GroupingSource::Llm);
    let again = g.group(&e.view(0).swarm());
    assert_eq!(g.last_outcome().source, GroupingSource::Cache);
    assert_eq!(again.groups(), vec![vec![0], vec![1, 2]]);
    assert_eq!(s.seen.lock().unwrap().len(), 1, "the cache answered");
    // A new grouper reads the persisted cache.
    let mut g2 = LlmGrouper::new(c.clone())
        .unwrap()
        .with_cache_file(&file)
        .unwrap();
    assert_eq!(g2.cache_len(), 1);
    g2.group(&e.view(0).swarm());
    assert_eq!(g2.last_outcome().source, GroupingSource::Cache);
    // A corrupt cache file is an error, not silently replaced.
    std::fs::write(&file, "not json").unwrap();
    let err = LlmGrouper::new(c)
        .unwrap()
        .with_cache_file(&file)
        .unwrap_err();
    assert!(err.contains("cache.json"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn training_records_every_grouping_outcome_and_never_stalls() {
    use swarmpilot_trainer::config::{GrouperKind, TrainConfig};
    use swarmpilot_trainer::mappo::MappoTrainer;
    // Every other request gets a valid partition, the rest a server error.
    let s = serve(|i, _| {
        if i % 2 == 0 {
            ok_with(r#"{"groups": [[0, 1], [2]]}"#)
        } else {
            Act::Reply(500, vec![], "{}".into(), Duration::ZERO)
        }
    });
    let cfg = TrainConfig {
        envs: 4,
        epochs: 1,
        minibatches: 1,
        episodes: 8,
        grouper: GrouperKind::Llm,
        llm: cfg(&s, LlmMode::JsonObject, "SWP_TEST_KEY_UNSET", 5.0),
        ..TrainConfig::default()
    };
    let sc = swarmpilot_sim::Scenario::load(&cfg.scenario).unwrap();
    let mut t = MappoTrainer::new(cfg, sc).unwrap();
    let m = t.step().unwrap();
    let g = &m.grouping;
    // One grouping per episode start (4 envs, plus the episodes begun after
    // an early end), each one request: every outcome is counted.
    let total = g.count("llm") + g.count("fallback") + g.count("cache");
    assert!(total >= 4, "{g:?}");
    assert_eq!(total as usize, s.seen.lock().unwrap().len(), "{g:?}");
    assert!(g.count("llm") >= 1 && g.count("fallback") >= 1, "{g:?}");
    assert!(g.errors.iter().any(|e| e.contains("HTTP 500")), "{g:?}");
    let line = serde_json::to_value(&m).unwrap();
    assert!(line["grouping"]["counts"]["fallback"].as_u64().unwrap() >= 1);
}

#[test]
fn eval_flies_a_blob_with_llm_groups_and_counts_their_sources() {
    let s = serve(|_, _| ok_with(r#"{"uav_0": 0, "uav_1": 1, "uav_2": 0}"#));
    let blob =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/demo-3x8.blob");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_swarmpilot"))
        .args([
            "eval",
            "--scenario",
            "3x8",
            "--episodes",
            "4",
            "--seed",
            "3",
            "--json",
        ])
        .arg("--policy")
        .arg(&blob)
        .args(["--grouper", "llm", "--llm-base-url", &s.base_url])
        .args([
            "--llm-api-key-env",
            "SWP_TEST_KEY_UNSET",
            "--llm-mode",
            "json_schema",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["grouping"]["llm"], 4, "{v}");
    assert_eq!(
        s.seen.lock().unwrap().len(),
        4,
        "one request per episode start"
    );
    // The policy's own shaping is not the command line's: eval does not
    // offer the flags.
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_swarmpilot"))
        .args([
            "eval",
            "--scenario",
            "3x8",
            "--policy",
            "greedy",
            "--groups",
            "2",
        ])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unexpected argument '--groups'"));
}
