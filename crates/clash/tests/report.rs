//! `clash report`: the site of a clash run and of a baseline run, checked as files and in a
//! real browser (Debian's chromium driven by chromedriver over WebDriver). Without a
//! chromedriver the browser part is skipped with a message, unless `CLASH_REQUIRE_BROWSER=1`
//! (CI), where it fails.

mod common;

use common::{bin, generate, ok};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const SMALL: &str = r#"{
  "scene_sets": [["train", 1], ["val_unseen", 2], ["test", 1]],
  "splits": [
    {"name": "train", "scene_set": "train", "paths_per_scene": 2, "hide_goals": false},
    {"name": "val_seen", "scene_set": "train", "paths_per_scene": 1, "hide_goals": false},
    {"name": "val_unseen", "scene_set": "val_unseen", "paths_per_scene": 4, "hide_goals": false},
    {"name": "test", "scene_set": "test", "paths_per_scene": 1, "hide_goals": true}
  ]
}"#;

struct Runs {
    _root: tempfile::TempDir,
    clash: PathBuf,
    random: PathBuf,
}

fn runs() -> Runs {
    let root = tempfile::tempdir().expect("tmp");
    let data = generate(root.path(), SMALL, 5);
    let eval = |agent: &str| {
        let out = root.path().join(format!("run-{agent}"));
        let pvp: &[&str] = if agent == "clash" {
            &["--trace-pvp"]
        } else {
            &[]
        };
        ok(bin()
            .args([
                "eval",
                "--split",
                "val_unseen",
                "--agent",
                agent,
                "--limit",
                "6",
            ])
            .args(pvp)
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("eval"));
        out
    };
    Runs {
        clash: eval("clash"),
        random: eval("random"),
        _root: root,
    }
}

fn report(run: &Path) -> (PathBuf, String) {
    let site = run.join("site");
    let out = bin()
        .arg("report")
        .arg(run)
        .arg("--out")
        .arg(&site)
        .output()
        .expect("report");
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    ok(out);
    (site, stderr)
}

fn episode_ids(run: &Path) -> Vec<u64> {
    let mut ids: Vec<u64> = std::fs::read_to_string(run.join("episodes.jsonl"))
        .expect("episodes")
        .lines()
        .map(|l| {
            serde_json::from_str::<Value>(l).expect("json")["episode_id"]
                .as_u64()
                .expect("id")
        })
        .collect();
    ids.sort();
    ids
}

#[test]
fn report_sites_as_files_then_in_a_browser() {
    let r = runs();
    // The clash run: every episode has a page with its decisions, the map is drawn once.
    let (site, _) = report(&r.clash);
    let index = std::fs::read_to_string(site.join("index.html")).expect("index");
    let ids = episode_ids(&r.clash);
    assert_eq!(ids.len(), 6);
    for id in &ids {
        assert!(
            index.contains(&format!("href=\"episodes/{id}.html\"")),
            "index lacks episode {id}"
        );
        let page = std::fs::read_to_string(site.join(format!("episodes/{id}.html"))).expect("page");
        assert!(
            page.contains("id=\"decisions\""),
            "episode {id} has no decisions"
        );
        assert!(page.contains("../maps/"), "episode {id} has no map");
    }
    assert!(index.contains("SR, OSR, SPL vs success distance"));
    // Every decision's visual prompt (--trace-pvp) is in the site, under the trace's name.
    let trace = std::fs::read_to_string(r.clash.join("trace.jsonl")).expect("trace");
    for line in trace.lines() {
        let t: Value = serde_json::from_str(line).expect("json");
        let rel = t["pvp"].as_str().unwrap_or_else(|| panic!("no pvp in {t}"));
        assert!(site.join(rel).is_file(), "{rel} is not in the site");
    }
    let maps = std::fs::read_dir(site.join("maps")).expect("maps").count();
    assert!((1..=2).contains(&maps), "{maps} maps for two scenes");
    // The baseline run: no trace, said on the page and printed, not an error.
    let (bsite, stderr) = report(&r.random);
    assert!(stderr.contains("trace.jsonl"), "{stderr}");
    let bindex = std::fs::read_to_string(bsite.join("index.html")).expect("index");
    assert!(
        bindex.contains("This run lacks"),
        "baseline index says nothing is missing"
    );
    // --episode --gif: an animated GIF, one frame per decision plus the end.
    let gif = r.clash.join("ep.gif");
    ok(bin()
        .arg("report")
        .arg(&r.clash)
        .args(["--episode", &ids[0].to_string(), "--gif"])
        .arg(&gif)
        .output()
        .expect("gif"));
    let bytes = std::fs::read(&gif).expect("gif file");
    assert!(bytes.starts_with(b"GIF89a"), "not a GIF");
    let frames = image::AnimationDecoder::into_frames(
        image::codecs::gif::GifDecoder::new(std::io::Cursor::new(bytes)).expect("decode"),
    )
    .count();
    assert!(frames >= 2, "{frames} frames");
    // A run folder without episodes is an error naming the file.
    let empty = tempfile::tempdir().expect("tmp");
    std::fs::write(empty.path().join("summary.json"), "{}").expect("write");
    let out = bin()
        .arg("report")
        .arg(empty.path())
        .output()
        .expect("report");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("episodes.jsonl"));

    let Some(driver) = Driver::start() else {
        assert!(
            std::env::var("CLASH_REQUIRE_BROWSER").as_deref() != Ok("1"),
            "CLASH_REQUIRE_BROWSER=1 but no chromedriver/chromium found"
        );
        eprintln!("skipped the browser part: no chromedriver and chromium on PATH (apt install chromium chromium-driver)");
        return;
    };
    let b = driver.session();
    // Index: loads without console errors; sorting and filtering change the rows.
    b.go(&site.join("index.html"));
    let ids_now = |b: &Session| -> Vec<u64> {
        let v = b.js("return Array.from(document.querySelectorAll('#episodes tbody tr')).filter(r => !r.hidden).map(r => parseInt(r.cells[0].dataset.v, 10));");
        v.as_array()
            .expect("rows")
            .iter()
            .map(|x| x.as_u64().expect("id"))
            .collect()
    };
    assert_eq!(ids_now(&b), ids, "index rows, sorted by episode");
    b.click("#episodes thead th:nth-child(1)");
    let mut desc = ids.clone();
    desc.reverse();
    assert_eq!(
        ids_now(&b),
        desc,
        "a second click on the episode column sorts descending"
    );
    b.click("#episodes thead th:nth-child(4)");
    let ne: Vec<f64> = b
        .js("return Array.from(document.querySelectorAll('#episodes tbody tr')).map(r => parseFloat(r.cells[3].dataset.v));")
        .as_array()
        .expect("ne")
        .iter()
        .map(|x| x.as_f64().expect("f"))
        .collect();
    assert!(
        ne.windows(2).all(|w| w[0] <= w[1]),
        "NE column not sorted: {ne:?}"
    );
    let successes = b
        .js("return document.querySelectorAll('#episodes tbody tr[data-success=\"true\"]').length;")
        .as_u64()
        .expect("n") as usize;
    b.js("const f = document.getElementById('filter'); f.value = 'failure'; f.dispatchEvent(new Event('change')); return 0;");
    assert_eq!(
        ids_now(&b).len(),
        ids.len() - successes,
        "the failure filter"
    );
    b.js("const f = document.getElementById('filter'); f.value = 'success'; f.dispatchEvent(new Event('change')); return 0;");
    assert_eq!(ids_now(&b).len(), successes, "the success filter");
    b.assert_no_console_errors("index.html");
    // An episode page with several decisions: the slider and the arrow keys change the step
    // shown and its probabilities.
    let page = ids
        .iter()
        .map(|id| site.join(format!("episodes/{id}.html")))
        .max_by_key(|p| {
            std::fs::read_to_string(p)
                .map(|t| t.matches("\"step\":").count())
                .unwrap_or(0)
        })
        .expect("a page");
    b.go(&page);
    let decisions = b
        .js("return JSON.parse(document.getElementById('decisions').textContent).length;")
        .as_u64()
        .expect("n");
    assert!(
        decisions >= 2,
        "{} has {decisions} decisions",
        page.display()
    );
    let shown = |b: &Session| -> (String, String) {
        let v = b.js("return [document.getElementById('step-no').textContent, document.querySelector('#step table.probs').innerText];");
        (
            v[0].as_str().expect("no").to_string(),
            v[1].as_str().expect("probs").to_string(),
        )
    };
    let first = shown(&b);
    assert_eq!(first.0, "1");
    let facts = b.js("return document.querySelector('#step table.kv').innerText;");
    let facts = facts.as_str().expect("facts");
    assert!(
        facts.contains("until the next decision") && facts.contains(" actions)"),
        "decision 1's low-level actions are not shown: {facts}"
    );
    b.js("const s = document.getElementById('slider'); s.value = '1'; s.dispatchEvent(new Event('input')); return 0;");
    let second = shown(&b);
    assert_eq!(second.0, "2", "the slider moved to decision 2");
    let want: Value = b.js("const d = JSON.parse(document.getElementById('decisions').textContent)[1]; return d.rsmp_probs.map(p => p.toFixed(3));");
    for p in want.as_array().expect("probs") {
        assert!(
            second.1.contains(p.as_str().expect("p")),
            "decision 2's probability {p} not shown: {}",
            second.1
        );
    }
    // Each decision shows its own panoramic visual prompt, loaded from the site.
    let pvp = |b: &Session| -> (String, u64) {
        let v = b.js("const i = document.getElementById('pvp'); return i ? [i.getAttribute('src'), i.complete ? i.naturalWidth : -1] : ['', 0];");
        (
            v[0].as_str().expect("src").to_string(),
            v[1].as_i64().expect("width").max(0) as u64,
        )
    };
    let wait_loaded = |b: &Session| {
        let t = Instant::now();
        loop {
            let (src, w) = pvp(b);
            if w > 0 || t.elapsed() > Duration::from_secs(10) {
                return (src, w);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    let (src2, w2) = wait_loaded(&b);
    assert!(
        src2.starts_with("../pvp/"),
        "decision 2 shows no visual prompt: {src2:?}"
    );
    assert_eq!(w2, 1024, "decision 2's visual prompt did not load");
    assert!(
        b.js("return document.querySelector('#step table.kv').innerText;")
            .as_str()
            .is_some_and(|t| t.contains("τ =")),
        "τ is not shown"
    );
    b.key("\u{E012}"); // ArrowLeft
    let (src1, _) = wait_loaded(&b);
    assert_ne!(src1, src2, "decisions 1 and 2 show the same image");
    assert_eq!(shown(&b), first, "ArrowLeft went back to decision 1");
    b.key("\u{E014}"); // ArrowRight
    assert_eq!(shown(&b).0, "2");
    let marks = b
        .js("return document.querySelectorAll('#step-marks circle').length;")
        .as_u64()
        .expect("n");
    assert!(
        marks >= 2,
        "the decision's robot and candidates are not drawn ({marks})"
    );
    // Decision 2's topological map: at least two visited nodes with an edge, and ghosts.
    let drawn = b.js("return ['circle.node', 'circle.ghost', 'line.edge'].map(c => document.querySelectorAll('#step-marks ' + c).length);");
    let drawn: Vec<u64> = drawn
        .as_array()
        .expect("counts")
        .iter()
        .map(|v| v.as_u64().expect("n"))
        .collect();
    assert!(
        drawn[0] >= 2 && drawn[1] >= 1 && drawn[2] >= 1,
        "topological map not drawn (nodes, ghosts, edges = {drawn:?})"
    );
    b.assert_no_console_errors("the episode page");
    // The baseline's index loads cleanly too.
    b.go(&bsite.join("index.html"));
    assert_eq!(ids_now(&b).len(), 6);
    b.assert_no_console_errors("the baseline's index");
}

/// chromedriver on a free port, killed on drop.
struct Driver {
    child: Child,
    url: String,
}

impl Driver {
    fn start() -> Option<Driver> {
        let exe = ["chromedriver", "/usr/bin/chromedriver"]
            .into_iter()
            .find(|e| {
                Command::new(e)
                    .arg("--version")
                    .output()
                    .is_ok_and(|o| o.status.success())
            })?;
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .ok()?
            .local_addr()
            .ok()?
            .port();
        let child = Command::new(exe)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .ok()?;
        let url = format!("http://127.0.0.1:{port}");
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(20) {
            if ureq::get(&format!("{url}/status")).call().is_ok() {
                return Some(Driver { child, url });
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        panic!("chromedriver did not answer on {url} within 20 s");
    }

    fn session(&self) -> Session {
        let binary = ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
            .into_iter()
            .find(|p| Path::new(p).exists());
        let mut opts = json!({"args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--allow-file-access-from-files"]});
        if let Some(b) = binary {
            opts["binary"] = json!(b);
        }
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": opts,
            "goog:loggingPrefs": {"browser": "ALL"}
        }}});
        let v = post(&format!("{}/session", self.url), &caps);
        let id = v["value"]["sessionId"]
            .as_str()
            .unwrap_or_else(|| panic!("no session: {v}"))
            .to_string();
        Session {
            base: format!("{}/session/{id}", self.url),
        }
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn post(url: &str, body: &Value) -> Value {
    match ureq::post(url).send_json(body.clone()) {
        Ok(r) => r.into_json().expect("WebDriver answered non-JSON"),
        Err(ureq::Error::Status(code, r)) => {
            panic!(
                "WebDriver {url}: HTTP {code}: {}",
                r.into_string().unwrap_or_default()
            )
        }
        Err(e) => panic!("WebDriver {url}: {e}"),
    }
}

/// One browser session: the few WebDriver commands the test needs.
struct Session {
    base: String,
}

impl Session {
    fn go(&self, file: &Path) {
        let url = format!("file://{}", file.canonicalize().expect("path").display());
        post(&format!("{}/url", self.base), &json!({ "url": url }));
    }

    fn js(&self, script: &str) -> Value {
        post(
            &format!("{}/execute/sync", self.base),
            &json!({"script": script, "args": []}),
        )["value"]
            .clone()
    }

    fn click(&self, css: &str) {
        let v = post(
            &format!("{}/element", self.base),
            &json!({"using": "css selector", "value": css}),
        );
        let id = v["value"]
            .as_object()
            .and_then(|o| o.values().next())
            .and_then(Value::as_str)
            .unwrap_or_else(|| panic!("no element {css}: {v}"))
            .to_string();
        post(&format!("{}/element/{id}/click", self.base), &json!({}));
    }

    fn key(&self, key: &str) {
        post(
            &format!("{}/actions", self.base),
            &json!({"actions": [{"type": "key", "id": "keyboard", "actions": [
                {"type": "keyDown", "value": key}, {"type": "keyUp", "value": key}]}]}),
        );
    }

    /// The browser console has no SEVERE entry (script errors, failed loads).
    fn assert_no_console_errors(&self, what: &str) {
        let v = post(
            &format!("{}/se/log", self.base),
            &json!({"type": "browser"}),
        );
        let severe: Vec<&Value> = v["value"]
            .as_array()
            .map(|a| a.iter().filter(|e| e["level"] == "SEVERE").collect())
            .unwrap_or_default();
        assert!(severe.is_empty(), "console errors on {what}: {severe:?}");
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        let _ = ureq::delete(&self.base).call();
    }
}
