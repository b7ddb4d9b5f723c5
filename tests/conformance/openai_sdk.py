"""The mock LLM, checked by the official `openai` Python client with strict response validation.

Run by tests/conformance.rs with the venv's Python: `openai_sdk.py SERVERS_JSON`, where the JSON maps
each fault name (normal, rate_429, rate_500, slow, reset, malformed, empty_choices, oversize,
no_code) to the base URL of a mock that injects it on every request. Prints one line per check and
exits non-zero if any fails. A missing `openai` package is a failure, never a skip.
"""

import json
import sys
import traceback

try:
    import openai
    from openai.types import Model
    from openai.types.chat import ChatCompletion, ChatCompletionChunk
except ImportError as e:  # pragma: no cover - the point is to fail loudly
    print(f"FAIL: the openai package is not installed in this Python ({sys.executable}): {e}; "
          "run scripts/bootstrap (it installs python/requirements-dev.txt)")
    sys.exit(2)

MESSAGES = [
    {"role": "system", "content": "You write Python."},
    {"role": "user", "content": "Write a heuristic."},
]
failures = []


def client(url, timeout=10.0):
    # No retries: each fault must surface as the SDK's exception at the first response.
    return openai.OpenAI(base_url=url, api_key="sk-conformance", max_retries=0, timeout=timeout,
                         _strict_response_validation=True)


def check(name, fn):
    try:
        fn()
        print(f"ok   {name}")
    except Exception as e:  # noqa: BLE001 - report every kind of failure
        failures.append(name)
        print(f"FAIL {name}: {type(e).__name__}: {e}")
        traceback.print_exc(limit=3)


def strict(model, value):
    """Validates `value` (a dict) against a pydantic model in strict mode: every required field present,
    no coercion of types."""
    return model.model_validate(value, strict=True)


def expect(exc_type, fn, **attrs):
    try:
        fn()
    except exc_type as e:
        for k, v in attrs.items():
            got = getattr(e, k, None)
            assert got == v, f"{exc_type.__name__}.{k} is {got!r}, expected {v!r}"
        if isinstance(e, openai.APIStatusError):
            body = e.body if isinstance(e.body, dict) else {}
            # OpenAI's error shape: the SDK hands over the inner object.
            for key in ("message", "type", "param", "code"):
                assert key in body, f"the error body lacks {key!r}: {e.body!r}"
            assert e.response.headers.get("content-type", "").startswith("application/json"), e.response.headers
        return e
    raise AssertionError(f"no {exc_type.__name__} was raised")


def completion(url, **kw):
    return client(url, **kw).chat.completions.create(model="mock-model", messages=MESSAGES)


def normal(url):
    raw = client(url).chat.completions.with_raw_response.create(model="mock-model", messages=MESSAGES)
    body = json.loads(raw.http_response.text)
    c = strict(ChatCompletion, body)
    assert c.object == "chat.completion" and c.created > 0 and c.id and c.model == "mock-model", body.keys()
    assert c.system_fingerprint, "no system_fingerprint"
    choice = c.choices[0]
    assert choice.finish_reason == "stop" and choice.message.role == "assistant"
    assert "def predict_trajectory" in choice.message.content
    assert c.usage.total_tokens == c.usage.prompt_tokens + c.usage.completion_tokens > 0
    # The SDK's own parse (strict validation on) agrees.
    parsed = raw.parse()
    assert parsed.choices[0].message.content == choice.message.content


def streaming(url):
    stream = client(url).chat.completions.create(model="mock-model", messages=MESSAGES, stream=True,
                                                 stream_options={"include_usage": True})
    chunks = list(stream)
    assert len(chunks) >= 3, f"{len(chunks)} chunks"
    text, finish, usage = "", None, None
    for chunk in chunks:
        strict(ChatCompletionChunk, chunk.to_dict())
        assert chunk.object == "chat.completion.chunk" and chunk.created > 0
        for choice in chunk.choices:
            text += choice.delta.content or ""
            finish = choice.finish_reason or finish
        usage = chunk.usage or usage
    assert "def predict_trajectory" in text, text[:200]
    assert finish == "stop", finish
    assert usage is not None and usage.completion_tokens > 0, "no usage chunk"
    assert chunks[-1].choices == [] and chunks[-1].usage is not None
    # Without include_usage, no usage chunk.
    plain = list(client(url).chat.completions.create(model="mock-model", messages=MESSAGES, stream=True))
    assert all(c.usage is None for c in plain) and all(c.choices for c in plain)


def models(url):
    page = client(url).models.list()
    assert page.data, "no model listed"
    for m in page.data:
        strict(Model, m.to_dict())
    one = client(url).models.retrieve("gpt-4o-mini")
    assert one.id == "gpt-4o-mini" and one.object == "model"


def refusals_by_status(url):
    c = client(url)
    cases = [
        ("status-401", openai.AuthenticationError, "invalid_api_key"),
        ("status-403", openai.PermissionDeniedError, None),
        ("status-404", openai.NotFoundError, "model_not_found"),
        ("status-400", openai.BadRequestError, None),
        ("status-429-quota", openai.RateLimitError, "insufficient_quota"),
        ("status-500", openai.InternalServerError, None),
    ]
    for model, exc, code in cases:
        e = expect(exc, lambda m=model: c.chat.completions.create(model=m, messages=MESSAGES))
        if code:
            assert e.code == code, (model, e.code)
        # The same error when streaming is asked.
        expect(exc, lambda m=model: c.chat.completions.create(model=m, messages=MESSAGES, stream=True))
    # An unknown route is a JSON 404 too.
    expect(openai.NotFoundError, lambda: c.get("/nowhere", cast_to=object))


def rate_limited(url):
    seen_retry_after = False
    for _ in range(8):
        e = expect(openai.RateLimitError, lambda: completion(url), code="rate_limit_exceeded", type="requests")
        seen_retry_after |= "retry-after" in e.response.headers
    assert seen_retry_after, "no 429 carried Retry-After in 8 tries (half of them should)"
    expect(openai.RateLimitError, lambda: client(url).chat.completions.create(model="m", messages=MESSAGES, stream=True))


def server_error(url):
    statuses = set()
    for _ in range(9):
        e = expect(openai.InternalServerError, lambda: completion(url), type="server_error")
        statuses.add(e.status_code)
    assert statuses <= {500, 502, 503} and statuses, statuses


def slow(url):
    expect(openai.APITimeoutError, lambda: completion(url, timeout=0.5))
    expect(openai.APITimeoutError,
           lambda: list(client(url, timeout=0.5).chat.completions.create(model="m", messages=MESSAGES, stream=True)))


def reset(url):
    expect(openai.APIConnectionError, lambda: completion(url))
    expect(openai.APIConnectionError,
           lambda: list(client(url).chat.completions.create(model="m", messages=MESSAGES, stream=True)))


def malformed(url):
    # The SDK has no exception of its own for a body cut mid-JSON: it lets json's error through.
    expect(json.JSONDecodeError, lambda: completion(url))
    expect(json.JSONDecodeError,
           lambda: list(client(url).chat.completions.create(model="m", messages=MESSAGES, stream=True)))


def empty_choices(url):
    raw = client(url).chat.completions.with_raw_response.create(model="mock-model", messages=MESSAGES)
    c = strict(ChatCompletion, json.loads(raw.http_response.text))
    assert c.choices == [] and c.usage is not None
    chunks = list(client(url).chat.completions.create(model="m", messages=MESSAGES, stream=True))
    assert all(ch.choices == [] for ch in chunks)


def oversize(url):
    raw = client(url).chat.completions.with_raw_response.create(model="mock-model", messages=MESSAGES)
    c = strict(ChatCompletion, json.loads(raw.http_response.text))
    assert len(c.choices[0].message.content) >= 2 << 20 and c.id and c.model and c.usage


def no_code(url):
    c = completion(url)
    assert "def predict_trajectory" not in c.choices[0].message.content
    assert c.choices[0].finish_reason == "stop"


def main():
    servers = json.loads(sys.argv[1])
    print(f"openai {openai.__version__}, pydantic strict validation")
    check("normal answer (strict ChatCompletion)", lambda: normal(servers["normal"]))
    check("streaming (strict ChatCompletionChunk, usage chunk)", lambda: streaming(servers["normal"]))
    check("GET /v1/models", lambda: models(servers["normal"]))
    check("errors by status: 400 401 403 404 429-quota 500", lambda: refusals_by_status(servers["normal"]))
    check("fault rate_429 -> RateLimitError", lambda: rate_limited(servers["rate_429"]))
    check("fault rate_500 -> InternalServerError", lambda: server_error(servers["rate_500"]))
    check("fault rate_slow -> APITimeoutError", lambda: slow(servers["slow"]))
    check("fault rate_reset -> APIConnectionError", lambda: reset(servers["reset"]))
    check("fault rate_malformed -> json.JSONDecodeError (the SDK's way)", lambda: malformed(servers["malformed"]))
    check("fault rate_empty_choices -> a valid completion without choices", lambda: empty_choices(servers["empty_choices"]))
    check("fault rate_oversize -> a valid 2 MiB completion", lambda: oversize(servers["oversize"]))
    check("fault rate_no_code -> a valid completion without code", lambda: no_code(servers["no_code"]))
    if failures:
        print(f"{len(failures)} check(s) failed: {', '.join(failures)}")
        sys.exit(1)
    print("all checks passed")


if __name__ == "__main__":
    main()
