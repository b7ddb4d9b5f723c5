"""The LLM-free control's operators: perturb and mix the numeric constants of heuristics.

Runs in a sandboxed child of the evaluator worker (like a candidate). Sources are tokenized (never
executed); results are re-emitted by replacing number tokens in place, then checked with ast.parse.

- mutate: a random subset of the eligible constants is multiplied by exp(N(0, sigma)) (sign kept;
  integers stay integers and at least 1).
- crossover: when two sources share the same token skeleton, each constant comes from either parent;
  otherwise the better parent is mutated.

Eligible constants: floats, and integers that are not structural. Integers inside brackets (indices,
slices: `t[:, -2]`) and the values 0, 1, 2, 3, 8, 12, 13, 20 (the 8 observed and 12 predicted steps, the
20 samples, coordinate axes) are left alone, so shapes stay valid. A request with `lengths` [obs, pred]
(a custom dataset's) protects obs, pred, pred + 1 and obs + pred instead of 8, 12, 13 and 20's lengths.
"""

import ast
import io
import json
import math
import random
import tokenize

STRUCTURAL = {0, 1, 2, 3, 8, 12, 13, 20}
SKIP = {tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT, tokenize.ENDMARKER}


def _tokens(source):
    return list(tokenize.generate_tokens(io.StringIO(source).readline))


def _eligible(tokens, structural):
    depth = 0
    out = []
    for i, tok in enumerate(tokens):
        if tok.type == tokenize.OP and tok.string in "([{":
            depth += tok.string == "["
        if tok.type == tokenize.OP and tok.string == "]":
            depth -= 1
        if tok.type != tokenize.NUMBER or tok.string[-1:] in "jJ":
            continue
        try:
            value = ast.literal_eval(tok.string)
        except (ValueError, SyntaxError):
            continue
        if isinstance(value, int) and (depth > 0 or value in structural):
            continue
        out.append((i, value))
    return out


def _replace(source, tokens, replacements):
    lines = source.splitlines(keepends=True)
    # Last token first, so earlier positions on a line stay valid.
    for i, text in sorted(replacements.items(), key=lambda kv: tokens[kv[0]].start, reverse=True):
        (row, col), (erow, ecol) = tokens[i].start, tokens[i].end
        if row != erow:
            continue
        line = lines[row - 1]
        lines[row - 1] = line[:col] + text + line[ecol:]
    return "".join(lines)


def _format(old, new):
    if isinstance(old, int):
        return str(max(1, int(round(new))))
    return repr(float(f"{new:.6g}"))


def mutate(source, seed, sigma=0.3, fraction=0.5, structural=STRUCTURAL):
    rng = random.Random(seed)
    tokens = _tokens(source)
    eligible = _eligible(tokens, structural)
    if not eligible:
        return source
    chosen = [e for e in eligible if rng.random() < fraction] or [rng.choice(eligible)]
    replacements = {}
    for i, value in chosen:
        factor = math.exp(rng.gauss(0.0, sigma))
        replacements[i] = _format(value, value * factor)
    result = _replace(source, tokens, replacements)
    ast.parse(result)
    return result


def _skeleton(tokens):
    return [(t.type, "#" if t.type == tokenize.NUMBER else t.string) for t in tokens if t.type not in SKIP]


def crossover(worse, better, seed, structural=STRUCTURAL):
    a, b = _tokens(worse), _tokens(better)
    if _skeleton(a) != _skeleton(b):
        return mutate(better, seed, structural=structural)
    rng = random.Random(seed)
    numbers_a = [i for i, t in enumerate(a) if t.type == tokenize.NUMBER]
    numbers_b = [i for i, t in enumerate(b) if t.type == tokenize.NUMBER]
    replacements = {}
    for ia, ib in zip(numbers_a, numbers_b):
        if rng.random() < 0.5:
            replacements[ib] = a[ia].string
    result = _replace(better, b, replacements)
    ast.parse(result)
    return result if result != better else mutate(better, seed, structural=structural)


def transform(request_json):
    """{"op": "mutate"|"crossover", "sources": [...], "seed": int} -> JSON {"ok", "source"|"message"}."""
    request = json.loads(request_json)
    structural = STRUCTURAL
    if request.get("lengths"):
        obs, pred = (int(v) for v in request["lengths"])
        structural = {0, 1, 2, 3, 20, obs, pred, pred + 1, obs + pred}
    try:
        if request["op"] == "mutate":
            source = mutate(request["sources"][0], request["seed"], structural=structural)
        else:
            source = crossover(request["sources"][0], request["sources"][1], request["seed"], structural)
        return json.dumps({"ok": True, "source": source, "scenes_done": 0})
    except Exception as err:
        return json.dumps({"ok": False, "kind": "python_error", "message": f"{type(err).__name__}: {err}"})
