"""``Agent("clash")`` with a large reasoner behind an OpenAI-compatible URL: a small server of
the test's own answers every request with the first candidate the prompt lists, so the
agent's decisions are fixed by what it asks; driven from Python it must ask what
``clash eval --agent clash --rlmr URL`` asks and score the same."""

import json
import re
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

import clash
from conftest import clash_eval, same
from test_vln_env import run_episode

N = 6
CANDIDATE = re.compile(r"^- (g\d+|stop):", re.MULTILINE)


class FirstCandidateServer:
    """``POST /v1/chat/completions`` → the first listed candidate, as a JSON answer after a
    line of reasoning; counts requests and the ones that carried an image."""

    def __init__(self):
        self.requests = 0
        self.with_image = 0
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                user = body["messages"][-1]["content"]
                if isinstance(user, list):
                    server.with_image += any(p.get("type") == "image_url" for p in user)
                    user = " ".join(p.get("text", "") for p in user)
                server.requests += 1
                m = CANDIDATE.search(user)
                choice = m.group(1) if m else "stop"
                text = f'Step 5: the first listed. {{"decision": "{choice}", "confidence": 0.9, "reason": "first"}}'
                out = json.dumps({"choices": [{"index": 0, "message": {"role": "assistant", "content": text},
                                               "finish_reason": "stop"}]}).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(out)))
                self.end_headers()
                self.wfile.write(out)

            def log_message(self, *args):
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self):
        self.httpd.shutdown()


@pytest.fixture
def server():
    s = FirstCandidateServer()
    yield s
    s.close()


def test_clash_from_python_asks_the_reasoner_and_scores_as_clash_eval(tmp_path, server):
    # τ = 0.9999: nearly every set holds more than one candidate, so the reasoner is asked.
    options = ["--tau", "0.9999", "--rlmr-model", "first-candidate"]
    ref = clash_eval(tmp_path, "clash", N, extra=["--rlmr", server.url, *options])
    asked_by_eval = server.requests
    assert asked_by_eval > N, f"clash eval asked the reasoner {asked_by_eval} times"
    env = clash.VlnEnv(limit=N, pose=True)
    a = clash.Agent("clash", rlmr=server.url, rlmr_options=options)
    assert "vlm:first-candidate" in a.name, a.name
    for i in range(N):
        info = run_episode(env, a, i)
        r = ref[info["episode_id"]]
        for k in ("ne", "sr", "spl", "steps"):
            assert same(info[k], r[k]), (info["episode_id"], k, info[k], r[k])
    assert server.requests - asked_by_eval == asked_by_eval, "Python asked a different number of times"
    assert server.with_image == server.requests, "the panoramic visual prompt went with every request"


def test_clash_needs_a_reasoner_url():
    with pytest.raises(ValueError, match="rlmr="):
        clash.Agent("clash")
    with pytest.raises(ValueError, match="geodesics"):
        clash.Agent("clash", rlmr="simulated")
    with pytest.raises(ValueError, match="not of `rsmp`"):
        clash.Agent("rsmp", rlmr="http://127.0.0.1:9/v1")


def test_bad_reasoner_options_name_the_flag():
    with pytest.raises(ValueError, match="--no-such-flag"):
        clash.Agent("clash", rlmr="http://127.0.0.1:9/v1", rlmr_options=["--no-such-flag"])
    with pytest.raises(ValueError, match="--tau"):
        clash.Agent("clash", rlmr="http://127.0.0.1:9/v1", rlmr_options=["--tau", "1.5"])


def test_an_unreachable_reasoner_is_a_counted_fallback_not_a_crash():
    # Nothing listens on port 9: every request fails, UCM falls back to RSMP's choice and
    # the episode ends as RSMP alone would end it.
    env = clash.VlnEnv(limit=1, pose=True)
    a = clash.Agent("clash", rlmr="http://127.0.0.1:9/v1",
                    rlmr_options=["--tau", "0.9999", "--rlmr-timeout", "2", "--rlmr-retries", "0"])
    info = run_episode(env, a, 0)
    ref = clash.Agent("rsmp")
    info_rsmp = run_episode(env, ref, 0)
    for k in ("ne", "sr", "steps"):
        assert same(info[k], info_rsmp[k]), (k, info[k], info_rsmp[k])
