"""The Gemini annotator plugin against a loopback HTTP server speaking generateContent JSON.

The server is a real ``http.server`` on 127.0.0.1 in a thread; each test scripts its
replies (status, headers, body, delay, a cut-off body) and inspects the recorded requests.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

try:
    import bop_vlm_gemini  # noqa: F401
except ImportError as exc:  # pragma: no cover - an install step is missing
    raise ImportError("the Gemini plugin is not installed: run "
                      "`.venv/bin/pip install -e plugins/vlm_gemini`") from exc

from bop_vlm_gemini.annotator import GeminiAnnotator
from bop_vlm_gemini.errors import (
    GeminiBudgetError,
    GeminiConfigError,
    GeminiRequestError,
    GeminiUnavailableError,
    PromptTemplateError,
)
from bop_vlm_gemini.prompts import load_template, parse_template

from bop_core.data.annotation import SkillVocabulary
from bop_core.data.demonstration import SkillClip, Snapshot
from bop_core.errors import AnnotationError
from bop_core.graph.construction import build_graph
from bop_core.plugins import list_backends, load_backend
from bop_core.scenarios.forklift_symbolic import generate_demonstrations, vocabulary

API_KEY = "AIzaTEST-secret-key-0123456789"
MODEL = "gemini-test-flash"
VOCABULARY = SkillVocabulary(skills=["navigate", "load_pallet", "unload_pallet"],
                             hints="number of pallets, agent location, pallet loaded")


# --- the loopback server ----------------------------------------------------------------

@dataclass
class Reply:
    """One scripted reply: JSON (dict) or raw bytes, with optional delay and cut-off."""

    status: int = 200
    body: Any = None
    headers: dict[str, str] = field(default_factory=dict)
    delay_s: float = 0.0
    cut_off: bool = False  # announce the full length, send half, close the connection


def envelope(text: str, finish: str = "STOP") -> dict:
    return {"candidates": [{"content": {"role": "model", "parts": [{"text": text}]},
                            "finishReason": finish, "index": 0}],
            "usageMetadata": {"promptTokenCount": 10, "totalTokenCount": 20}}


def answer(**fields: Any) -> dict:
    return envelope(json.dumps(fields))


class FakeGemini:
    """A generateContent server: scripted replies first, then ``default(request)``."""

    def __init__(self) -> None:
        self.requests: list[dict[str, Any]] = []
        self.script: deque[Reply] = deque()
        self.default: Callable[[dict], Reply] = lambda _req: Reply(
            body=answer(same=True, confidence=0.9, rationale="default"))
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args: Any) -> None:
                pass

            def do_POST(self) -> None:  # noqa: N802 - http.server's naming
                length = int(self.headers.get("content-length", 0))
                raw = self.rfile.read(length)
                request = {"path": self.path,
                           "headers": {k.lower(): v for k, v in self.headers.items()},
                           "json": json.loads(raw)}
                server.requests.append(request)
                reply = server.script.popleft() if server.script else server.default(request)
                if reply.delay_s:
                    time.sleep(reply.delay_s)
                data = reply.body if isinstance(reply.body, bytes) else \
                    json.dumps(reply.body).encode()
                try:
                    self.send_response(reply.status)
                    self.send_header("content-type", "application/json")
                    self.send_header("content-length", str(len(data)))
                    for key, value in reply.headers.items():
                        self.send_header(key, value)
                    self.end_headers()
                    self.wfile.write(data[:len(data) // 2] if reply.cut_off else data)
                    self.wfile.flush()
                except (BrokenPipeError, ConnectionResetError):
                    pass
                if reply.cut_off:
                    self.close_connection = True

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever,
                                       kwargs={"poll_interval": 0.05}, daemon=True)
        self.thread.start()

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1beta"

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server():
    fake = FakeGemini()
    yield fake
    fake.close()


@pytest.fixture(autouse=True)
def no_ambient_settings(monkeypatch, tmp_path: Path):
    """Tests never see the developer's key, config file or cache."""
    for name in ("GEMINI_API_KEY", "GOOGLE_API_KEY", "BOP_GEMINI_MODEL", "BOP_GEMINI_BASE_URL",
                 "BOP_GEMINI_CACHE_DIR"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("BOP_GEMINI_CONFIG", str(tmp_path / "no-such-config.toml"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg-cache"))


def make_annotator(server: FakeGemini, tmp_path: Path, **options: Any) -> GeminiAnnotator:
    sleeps = options.pop("sleeps", [])
    defaults: dict[str, Any] = {"api_key": API_KEY, "base_url": server.base_url,
                                "model": MODEL, "cache_dir": tmp_path / "cache",
                                "timeout_s": 2.0, "sleep": sleeps.append}
    defaults.update(options)
    return GeminiAnnotator(**defaults)


def image(seed: int, shape=(12, 16, 3)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=shape, dtype=np.uint8)


def snapshot(seed: int, demo: str = "demo_a", t: float = 0.0) -> Snapshot:
    return Snapshot(image=image(seed), time=t, metadata={"demonstration": demo})


def decode_image(part: dict) -> np.ndarray:
    data = part["inlineData"]
    assert data["mimeType"] == "image/png"
    with Image.open(io.BytesIO(base64.b64decode(data["data"]))) as picture:
        assert picture.format == "PNG"
        return np.array(picture)


# --- request shape ----------------------------------------------------------------------

def test_same_state_request_carries_prompt_images_schema_and_key_header(server, tmp_path):
    a, b = snapshot(1, "demo_a", 0.0), snapshot(2, "demo_b", 3.5)
    server.script.append(Reply(body=answer(same=False, confidence=0.73, rationale="moved")))
    judgement = make_annotator(server, tmp_path).same_state(a, b, "pallet count and location")
    assert (judgement.same, judgement.confidence, judgement.rationale) == (False, 0.73, "moved")
    [request] = server.requests
    assert request["path"] == f"/v1beta/models/{MODEL}:generateContent"
    assert request["headers"]["x-goog-api-key"] == API_KEY
    assert API_KEY not in request["path"] and "key=" not in request["path"]
    body = request["json"]
    parts = body["contents"][0]["parts"]
    prompt = parts[0]["text"]
    for sentence in ("assessing whether two snapshots represent\nthe SAME high-level world state",
                     "Focus on: pallet count and location, ignore everything else.",
                     "judge at the TASK level", "(video: demo_a at 0.0 s)",
                     "(video: demo_b at 3.5 s)", "You are an expert forklift operator"):
        assert sentence in prompt
    images = [p for p in parts if "inlineData" in p]
    assert len(images) == 2
    assert np.array_equal(decode_image(images[0]), a.image)
    assert np.array_equal(decode_image(images[1]), b.image)
    captions = [p["text"] for p in parts[1:] if "text" in p]
    assert captions == ["Image A:", "Image B:"]
    config = body["generationConfig"]
    assert config["responseMimeType"] == "application/json"
    schema = config["responseSchema"]
    assert schema["type"] == "OBJECT"
    assert schema["properties"]["same"]["type"] == "BOOLEAN"
    assert schema["properties"]["confidence"]["type"] == "NUMBER"
    assert set(schema["required"]) == {"same", "confidence"}


def test_classification_sends_ten_uniform_frames_summary_and_vocabulary_enum(server, tmp_path):
    frames = [image(100 + i, (8, 8, 3)) for i in range(25)]
    clip = SkillClip(demonstration_id="load_07", frames=frames,
                     trajectory_summary="22 steps over 2.1 s; dx: net +1.100, lift: net +0.550")
    server.script.append(Reply(body=answer(skill="Load Pallet", confidence=0.88)))
    label = make_annotator(server, tmp_path).classify_skill(clip, VOCABULARY)
    assert (label.name, label.confidence) == ("load_pallet", 0.88)
    body = server.requests[0]["json"]
    parts = body["contents"][0]["parts"]
    sent = [decode_image(p) for p in parts if "inlineData" in p]
    assert len(sent) == 10
    digests = [hashlib.sha256(f.tobytes()).hexdigest() for f in frames]
    positions = [digests.index(hashlib.sha256(s.tobytes()).hexdigest()) for s in sent]
    assert positions[0] == 0 and positions[-1] == 24
    gaps = np.diff(positions)
    assert gaps.min() >= 2 and gaps.max() <= 3  # evenly spread over 25 frames
    prompt = parts[0]["text"]
    assert "You are given: 10 video frames sampled uniformly across the clip." in prompt
    assert "Trajectory summary:\n22 steps over 2.1 s; dx: net +1.100, lift: net +0.550" in prompt
    assert "{navigate, load_pallet, unload_pallet}? Respond with the skill name only." in prompt
    schema = body["generationConfig"]["responseSchema"]
    assert schema["properties"]["skill"]["enum"] == VOCABULARY.skills


# --- errors, rate limits, slow and truncated replies ------------------------------------

def test_429_with_retry_after_and_503_are_retried_with_backoff(server, tmp_path):
    sleeps: list[float] = []
    server.script.extend([
        Reply(status=429, body={"error": {"code": 429, "message": "quota"}},
              headers={"Retry-After": "2"}),
        Reply(status=503, body={"error": {"code": 503, "message": "overloaded"}}),
        Reply(body=answer(same=True, confidence=0.95))])
    annotator = make_annotator(server, tmp_path, sleeps=sleeps, backoff_initial_s=0.5)
    judgement = annotator.same_state(snapshot(1), snapshot(2), "")
    assert judgement.same and judgement.confidence == 0.95
    assert len(server.requests) == 3 and annotator.requests_sent == 3
    assert sleeps[0] == 2.0  # the server's Retry-After
    assert 0.5 <= sleeps[1] <= 1.0  # backoff_initial * 2**1 * jitter in [0.5, 1]


def test_retry_after_beyond_the_cap_gives_up_at_once(server, tmp_path):
    server.script.append(Reply(status=429, body={"error": {"message": "slow down"}},
                               headers={"Retry-After": "3600"}))
    with pytest.raises(GeminiUnavailableError, match="Retry-After"):
        make_annotator(server, tmp_path, backoff_max_s=30).same_state(snapshot(1), snapshot(2),
                                                                      "")
    assert len(server.requests) == 1


def test_persistent_500s_raise_after_the_retries(server, tmp_path):
    server.default = lambda _r: Reply(status=500, body={"error": {"message": "internal"}})
    sleeps: list[float] = []
    annotator = make_annotator(server, tmp_path, max_retries=2, sleeps=sleeps)
    with pytest.raises(GeminiUnavailableError) as info:
        annotator.classify_skill(SkillClip(demonstration_id="d1", frames=[image(3)]), VOCABULARY)
    assert isinstance(info.value, AnnotationError)
    assert "3 attempt(s)" in str(info.value) and "HTTP 500: internal" in str(info.value)
    assert "classify_skill d1" in str(info.value)
    assert len(server.requests) == 3 and len(sleeps) == 2
    assert sleeps[1] > sleeps[0]  # exponential backoff


def test_slow_reply_times_out_and_is_retried(server, tmp_path):
    server.script.extend([Reply(body=answer(same=True, confidence=0.9), delay_s=1.0),
                          Reply(body=answer(same=False, confidence=0.8))])
    annotator = make_annotator(server, tmp_path, timeout_s=0.25)
    judgement = annotator.same_state(snapshot(1), snapshot(2), "")
    assert judgement.same is False and judgement.confidence == 0.8
    assert len(server.requests) == 2


def test_only_slow_replies_raise_a_timeout_error(server, tmp_path):
    server.default = lambda _r: Reply(body=answer(same=True, confidence=0.9), delay_s=0.6)
    with pytest.raises(GeminiUnavailableError, match="timed out after 0.2 s"):
        make_annotator(server, tmp_path, timeout_s=0.2, max_retries=1).same_state(
            snapshot(1), snapshot(2), "")


def test_cut_off_http_body_is_retried(server, tmp_path):
    server.script.extend([Reply(body=answer(same=True, confidence=0.9), cut_off=True),
                          Reply(body=answer(same=True, confidence=0.91))])
    judgement = make_annotator(server, tmp_path).same_state(snapshot(1), snapshot(2), "")
    assert judgement.confidence == 0.91 and len(server.requests) == 2


@pytest.mark.parametrize(("reply", "reason"), [
    (envelope('{"same": tr', finish="MAX_TOKENS"), "finishReason MAX_TOKENS"),
    (envelope('{"same": true, "confid'), "not valid JSON"),
    ({"promptFeedback": {"blockReason": "SAFETY"}}, "prompt blocked (SAFETY)"),
    (envelope("", finish="SAFETY"), "finishReason SAFETY"),
    ({"candidates": []}, "no candidates"),
    (answer(same="yes", confidence=0.9), "field 'same'"),
    (answer(same=True, confidence=1.7), "field 'confidence'"),
    (answer(confidence=0.9), "field 'same'"),
    (envelope('["same", 0.9]'), "expected an object"),
])
def test_unusable_state_answers_become_confidence_zero(server, tmp_path, reply, reason):
    server.script.append(Reply(body=reply))
    judgement = make_annotator(server, tmp_path).same_state(snapshot(1), snapshot(2), "")
    assert judgement.confidence == 0.0
    assert reason in judgement.rationale and "needs a human" in judgement.rationale
    assert len(server.requests) == 1  # content problems are not retried


@pytest.mark.parametrize(("reply", "name", "reason"), [
    (answer(skill="dance", confidence=0.99), "dance", "not in the vocabulary"),
    (envelope('{"skill": "navi', finish="MAX_TOKENS"), "<no answer>", "MAX_TOKENS"),
    ({"promptFeedback": {"blockReason": "OTHER"}}, "<no answer>", "blocked (OTHER)"),
])
def test_unusable_skill_answers_become_confidence_zero(server, tmp_path, reply, name, reason):
    server.script.append(Reply(body=reply))
    clip = SkillClip(demonstration_id="d", frames=[image(5)], trajectory_summary="x")
    label = make_annotator(server, tmp_path).classify_skill(clip, VOCABULARY)
    assert (label.name, label.confidence) == (name, 0.0)
    assert reason in label.rationale


def test_rejected_request_raises_without_retry_and_never_shows_the_key(server, tmp_path):
    server.script.append(Reply(status=400, body={"error": {
        "code": 400, "message": f"API key not valid: {API_KEY}", "status": "INVALID_ARGUMENT"}}))
    with pytest.raises(GeminiRequestError) as info:
        make_annotator(server, tmp_path).same_state(snapshot(1), snapshot(2), "")
    assert info.value.status == 400 and len(server.requests) == 1
    assert API_KEY not in str(info.value) and "API key not valid: ***" in str(info.value)


def test_request_budget_stops_before_sending(server, tmp_path):
    annotator = make_annotator(server, tmp_path, max_requests=2, use_cache=False)
    annotator.same_state(snapshot(1), snapshot(2), "")
    annotator.same_state(snapshot(3), snapshot(4), "")
    with pytest.raises(GeminiBudgetError, match="budget of this run \\(2 requests"):
        annotator.same_state(snapshot(5), snapshot(6), "")
    assert len(server.requests) == 2


def test_retries_count_against_the_budget(server, tmp_path):
    server.default = lambda _r: Reply(status=503, body={"error": {"message": "busy"}})
    with pytest.raises(GeminiBudgetError):
        make_annotator(server, tmp_path, max_requests=3, max_retries=10).same_state(
            snapshot(1), snapshot(2), "")
    assert len(server.requests) == 3


# --- cache ------------------------------------------------------------------------------

def test_cache_makes_a_rerun_free_and_is_keyed_by_images_and_prompt_version(server, tmp_path):
    counter = iter(range(1000))
    server.default = lambda _r: Reply(body=answer(same=True, confidence=0.5 + next(counter) / 1e4))
    first = make_annotator(server, tmp_path).same_state(snapshot(1), snapshot(2), "h")
    assert len(server.requests) == 1
    rerun = make_annotator(server, tmp_path)  # a new run, same cache directory
    assert rerun.same_state(snapshot(1), snapshot(2), "h") == first
    assert len(server.requests) == 1 and rerun.cache_hits == 1 and rerun.requests_sent == 0
    rerun.same_state(snapshot(1), snapshot(7), "h")  # other pixels: asked
    rerun.same_state(snapshot(1), snapshot(2), "other hints")  # other prompt text: asked
    assert len(server.requests) == 3
    # a new prompt version (same wording otherwise) misses the cache
    packaged = load_template("state_equivalence")
    prompts = tmp_path / "prompts"
    prompts.mkdir()
    (prompts / "state_equivalence.txt").write_text(
        "# name: state_equivalence\n# version: 2\n"
        f"# placeholders: {' '.join(sorted(packaged.placeholders))}\n---\n" + packaged.body)
    (prompts / "skill_classification.txt").write_text(
        "# name: skill_classification\n# version: 1\n# placeholders: domain_expert num_frames "
        "action_trajectory labels\n---\n${domain_expert} ${num_frames} ${action_trajectory} "
        "${labels}\n")
    bumped = make_annotator(server, tmp_path, prompts_dir=prompts)
    assert bumped.state_prompt.prompt_id == "state_equivalence@2"
    bumped.same_state(snapshot(1), snapshot(2), "h")
    assert len(server.requests) == 4


def test_unusable_answers_are_not_cached(server, tmp_path):
    server.script.extend([Reply(body={"promptFeedback": {"blockReason": "SAFETY"}}),
                          Reply(body=answer(same=True, confidence=0.9))])
    assert make_annotator(server, tmp_path).same_state(snapshot(1), snapshot(2), "").confidence \
        == 0.0
    assert make_annotator(server, tmp_path).same_state(snapshot(1), snapshot(2), "").confidence \
        == 0.9
    assert len(server.requests) == 2


def test_corrupt_cache_entry_is_ignored_and_replaced(server, tmp_path):
    make_annotator(server, tmp_path).same_state(snapshot(1), snapshot(2), "")
    [entry] = list((tmp_path / "cache").rglob("*.json"))
    entry.write_text('{"format": "bop-vlm-gemini-cache", "reply": ')
    judgement = make_annotator(server, tmp_path).same_state(snapshot(1), snapshot(2), "")
    assert judgement.confidence == 0.9 and len(server.requests) == 2
    assert json.loads(entry.read_text())["reply"]["finish_reason"] == "STOP"


# --- the API key ------------------------------------------------------------------------

def test_api_key_never_reaches_logs_files_or_reprs(server, tmp_path, caplog):
    caplog.set_level(logging.DEBUG)
    server.script.extend([Reply(status=503, body={"error": {"message": "busy"}}),
                          Reply(body={"promptFeedback": {"blockReason": "SAFETY"}})])
    annotator = make_annotator(server, tmp_path)
    annotator.same_state(snapshot(1), snapshot(2), "")
    annotator.same_state(snapshot(3), snapshot(4), "")
    annotator.classify_skill(SkillClip(demonstration_id="d", frames=[image(9)]), VOCABULARY)
    assert any("HTTP 503" in r.getMessage() for r in caplog.records)  # logging did happen
    assert all(API_KEY not in r.getMessage() for r in caplog.records)
    assert API_KEY not in caplog.text
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert files and all(API_KEY.encode() not in p.read_bytes() for p in files)
    for text in (repr(annotator), repr(annotator.client), repr(annotator.settings),
                 str(annotator.settings.api_key)):
        assert API_KEY not in text


def test_key_from_environment_or_config_file_and_missing_key_error(server, tmp_path,
                                                                   monkeypatch):
    base = {"base_url": server.base_url, "model": MODEL, "cache_dir": tmp_path / "c"}
    with pytest.raises(GeminiConfigError, match="GEMINI_API_KEY"):
        GeminiAnnotator(**base).same_state(snapshot(1), snapshot(2), "")
    assert server.requests == []
    config = tmp_path / "gemini.toml"
    config.write_text('api_key = "from-config-file"\nmodel = "gemini-from-file"\n')
    config.chmod(0o600)
    monkeypatch.setenv("BOP_GEMINI_CONFIG", str(config))
    from_file = GeminiAnnotator(base_url=server.base_url, cache_dir=tmp_path / "c")
    from_file.same_state(snapshot(1), snapshot(2), "")
    assert server.requests[-1]["headers"]["x-goog-api-key"] == "from-config-file"
    assert server.requests[-1]["path"].endswith("/models/gemini-from-file:generateContent")
    monkeypatch.setenv("GEMINI_API_KEY", "from-environment")
    GeminiAnnotator(**base, use_cache=False).same_state(snapshot(1), snapshot(2), "")
    assert server.requests[-1]["headers"]["x-goog-api-key"] == "from-environment"
    config.write_text('api_key = 12\n')
    with pytest.raises(GeminiConfigError, match="gemini.toml: field 'api_key' must be a string"):
        GeminiAnnotator(**base)


def test_snapshot_without_image_goes_to_review_without_a_request(server, tmp_path):
    judgement = make_annotator(server, tmp_path).same_state(Snapshot(), snapshot(2), "")
    assert judgement.confidence == 0.0 and "has no image" in judgement.rationale
    assert server.requests == []


# --- prompt templates -------------------------------------------------------------------

def test_packaged_templates_are_versioned_and_checked():
    state = load_template("state_equivalence")
    skill = load_template("skill_classification")
    assert state.prompt_id == "state_equivalence@1" and skill.prompt_id == "skill_classification@1"
    with pytest.raises(PromptTemplateError, match="missing \\['hints'\\]"):
        state.render(domain_expert="x", video_a="a", video_b="b")
    with pytest.raises(PromptTemplateError, match="broken.txt: the body uses placeholders"):
        parse_template("# name: n\n# version: 1\n# placeholders: a\n---\n${a} ${b}\n",
                       "broken.txt")
    with pytest.raises(PromptTemplateError, match="no '---' line"):
        parse_template("# name: n\n# version: 1\n", "headless.txt")


# --- plugin discovery and graph construction --------------------------------------------

def test_installed_plugin_is_found_through_the_entry_point(server, tmp_path):
    [info] = [b for b in list_backends("annotator") if b.name == "gemini"]
    assert info.distribution == "bop-vlm-gemini"
    annotator = load_backend("annotator", "gemini", api_key=API_KEY, base_url=server.base_url,
                             cache_dir=str(tmp_path / "c"))
    assert isinstance(annotator, GeminiAnnotator) and annotator.name == "gemini-2.5-flash"


def _pixel_key(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


def oracle_server(server: FakeGemini, demos) -> None:
    """Make ``server`` answer like a perfect VLM: it recognises the images it is sent."""
    state_of = {}
    skill_of = {}
    for demo in demos:
        for snap in (demo.start, demo.end):
            state_of[_pixel_key(snap.image)] = snap.ground_truth["state"]
        skill_of[_pixel_key(demo.frames[0])] = demo.ground_truth["skill"]

    def reply(request: dict) -> Reply:
        parts = request["json"]["contents"][0]["parts"]
        images = [decode_image(p) for p in parts if "inlineData" in p]
        if "skill" in request["json"]["generationConfig"]["responseSchema"]["properties"]:
            return Reply(body=answer(skill=skill_of[_pixel_key(images[0])], confidence=0.97))
        same = state_of[_pixel_key(images[0])] == state_of[_pixel_key(images[1])]
        return Reply(body=answer(same=same, confidence=0.93))

    server.default = reply


def test_graph_built_through_the_server_is_the_true_graph_and_refusals_go_to_review(
        server, tmp_path):
    demos = generate_demonstrations(2, seed=4)
    oracle_server(server, demos)
    annotator = make_annotator(server, tmp_path)
    graph, queue = build_graph(demos, annotator, vocabulary(), 0.6)
    assert queue.items == []
    def state(node: int) -> tuple:
        return tuple(graph.nodes[node].metadata["ground_truth_state"])

    shown = {(state(e.source), e.label, state(e.target)) for e in graph.edges}
    assert shown == {(d.start.ground_truth["state"], d.ground_truth["skill"],
                      d.end.ground_truth["state"]) for d in demos}
    states = [tuple(n.metadata["ground_truth_state"]) for n in graph.nodes.values()]
    assert len(states) == len(set(states))  # every true state is one node
    sent = len(server.requests)
    # the same build again costs nothing: every answer comes from the cache
    again, _ = build_graph(demos, make_annotator(server, tmp_path), vocabulary(), 0.6)
    assert len(server.requests) == sent and again.transitions() == graph.transitions()
    # a refused classification never enters the graph: its demonstration waits for review
    victim = demos[0]
    refusing = server.default

    def refuse_victim(request: dict) -> Reply:
        parts = request["json"]["contents"][0]["parts"]
        images = [decode_image(p) for p in parts if "inlineData" in p]
        if len(images) != 2 and _pixel_key(images[0]) == _pixel_key(victim.frames[0]):
            return Reply(body={"promptFeedback": {"blockReason": "SAFETY"}})
        return refusing(request)

    server.default = refuse_victim
    held, queue = build_graph(demos, make_annotator(server, tmp_path / "fresh"), vocabulary(),
                              0.6)
    [item] = queue.pending()
    assert item.kind == "classify_skill" and item.demonstration == victim.id
    assert item.reason == "unknown_label" and item.confidence == 0.0
    assert all(victim.id not in e.demonstrations for e in held.edges)


def test_bop_graph_and_annotate_with_the_gemini_backend_keep_the_key_out(server, tmp_path,
                                                                         monkeypatch, capsys):
    from bop_core.cli import main
    from bop_core.data.demonstration import save_demonstrations

    demos = generate_demonstrations(1, seed=6)
    oracle_server(server, demos)
    save_demonstrations(demos, tmp_path / "demos")
    vocab = tmp_path / "vocabulary.json"
    vocab.write_text(vocabulary().model_dump_json())
    monkeypatch.setenv("GEMINI_API_KEY", API_KEY)
    monkeypatch.setenv("BOP_GEMINI_BASE_URL", server.base_url)
    monkeypatch.setenv("BOP_GEMINI_CACHE_DIR", str(tmp_path / "cache"))
    run = tmp_path / "run"
    assert main(["graph", str(tmp_path / "demos"), "--vocabulary", str(vocab), "--out",
                 str(run), "--annotator", "gemini"]) == 0
    assert "flagged: 0 pending" in capsys.readouterr().out
    assert server.requests and all(r["headers"]["x-goog-api-key"] == API_KEY
                                   for r in server.requests)
    table = tmp_path / "table.json"
    assert main(["annotate", str(tmp_path / "demos"), "--evaluate", "--no-asp", "--annotator",
                 "gemini", "--annotator-option", f"api_key={API_KEY}", "--json",
                 str(table)]) == 0
    assert "Node matching" in capsys.readouterr().out
    assert json.loads(table.read_text())["node_accuracy"] == 1.0
    written = [p for p in tmp_path.rglob("*") if p.is_file() and p.suffix != ".png"]
    assert any(p.parent == run for p in written)
    assert all(API_KEY.encode() not in p.read_bytes() for p in written)
