#!/usr/bin/env python3
"""An example `provider = "command"` program: reads trajevo-rs's request (JSON on stdin: messages, model,
temperature, operator) and prints the answer on stdout, here taken from the mock LLM's strategy pool
(`trajevo-rs mock-answer`). Any program that follows this protocol can answer: a wrapper around `llm`,
`ollama run`, or your own script.

Environment: TRAJEVO_BIN (default: trajevo-rs on PATH); MOCK_FAIL_RATE (0..1: exit 3 with a message on
stderr that often, to exercise retries).
"""

import json
import os
import random
import subprocess
import sys

request = json.load(sys.stdin)
if random.random() < float(os.environ.get("MOCK_FAIL_RATE", "0")):
    print(f"mock failure for a {request.get('operator')} request", file=sys.stderr)
    sys.exit(3)
binary = os.environ.get("TRAJEVO_BIN", "trajevo-rs")
answer = subprocess.run([binary, "mock-answer"], input=json.dumps(request), capture_output=True, text=True, check=True)
sys.stdout.write(answer.stdout)
