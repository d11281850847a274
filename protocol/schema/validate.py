#!/usr/bin/env python3
"""Validates JSON message files against an entry point of protocol.schema.json.

    validate.py ENTRY FILE...        ENTRY: client_message, server_message or frame_header
    validate.py --manifest LIST      LIST: lines "ENTRY<TAB>FILE"

Prints one line per file, "FILE<TAB>valid" or "FILE<TAB>invalid<TAB>REASON", and exits 1 if any
file is invalid, 2 on a usage or schema error. Needs python3-jsonschema (Debian) >= 4.0.

Files are read the way the C++ parser reads messages (protocol/README.md section 2), so that the
two agree: strict UTF-8 without a byte-order mark, no escaped lone surrogates, no NaN or Infinity
literals, no number literal that overflows a double, no key given twice. Python's json module accepts all of these by
default.
"""
import json
import math
import sys
from pathlib import Path

import jsonschema

SCHEMA_PATH = Path(__file__).resolve().parent / "protocol.schema.json"
ENTRIES = ("client_message", "server_message", "frame_header")


class NotProtocolJson(ValueError):
    pass


def _reject_duplicates(pairs):
    seen = set()
    for key, _ in pairs:
        if key in seen:
            raise NotProtocolJson(f"key {key!r} given twice")
        seen.add(key)
    return dict(pairs)


def _reject_constant(name):
    raise NotProtocolJson(f"{name} is not JSON")


def _finite_float(literal):
    value = float(literal)
    if math.isinf(value):
        raise NotProtocolJson(f"number {literal[:32]} overflows a double")
    return value


def load_message(data: bytes):
    if data.startswith(b"\xef\xbb\xbf"):
        raise NotProtocolJson("starts with a byte-order mark")
    text = data.decode("utf-8")  # strict: raises on invalid UTF-8
    message = json.loads(text, object_pairs_hook=_reject_duplicates,
                         parse_constant=_reject_constant, parse_float=_finite_float)
    # An escaped lone surrogate ("\ud800") is no Unicode text; Python keeps it, encoding it fails.
    try:
        json.dumps(message, ensure_ascii=False).encode("utf-8")
    except UnicodeEncodeError as e:
        raise NotProtocolJson(f"a string holds a lone surrogate: {e.reason}") from None
    return message


def validators():
    schema = json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
    jsonschema.Draft202012Validator.check_schema(schema)
    result = {}
    for entry in ENTRIES:
        # The entry point as a schema of its own that keeps the root's $defs (and $id, so that
        # every $ref resolves inside this one file).
        sub = {"$schema": schema["$schema"], "$id": schema["$id"], "$defs": schema["$defs"],
               "$ref": f"#/$defs/{entry}"}
        result[entry] = jsonschema.Draft202012Validator(sub)
    return result


def explain(error):
    """Follows a oneOf over messages or commands into the branch whose "type" matched, so that
    the reason names the bad field rather than "not valid under any of the given schemas"."""
    while error.validator == "oneOf" and isinstance(error.instance, dict) and error.context:
        branches = {}
        for e in error.context:
            branches.setdefault(e.relative_schema_path[0], []).append(e)
        matched = [errs for errs in branches.values()
                   if not any(list(e.relative_path) == ["type"] for e in errs)]
        if len(matched) != 1:
            break
        error = jsonschema.exceptions.best_match(matched[0])
    return error


def check(validator, path):
    try:
        message = load_message(Path(path).read_bytes())
    except (NotProtocolJson, ValueError, UnicodeDecodeError, RecursionError) as e:
        return f"not JSON: {e}"
    errors = list(validator.iter_errors(message))
    if not errors:
        return None
    first = explain(jsonschema.exceptions.best_match(errors))
    where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in first.absolute_path)
    return f"message{where}: {first.message}"[:400]


def main(argv):
    if len(argv) >= 3 and argv[1] == "--manifest":
        pairs = []
        for line in Path(argv[2]).read_text(encoding="utf-8").splitlines():
            if line.strip():
                entry, _, path = line.partition("\t")
                pairs.append((entry, path))
    elif len(argv) >= 3 and argv[1] in ENTRIES:
        pairs = [(argv[1], path) for path in argv[2:]]
    else:
        print(__doc__, file=sys.stderr)
        return 2
    try:
        by_entry = validators()
    except (OSError, ValueError, jsonschema.SchemaError) as e:
        print(f"validate.py: cannot load {SCHEMA_PATH}: {e}", file=sys.stderr)
        return 2
    any_invalid = False
    for entry, path in pairs:
        if entry not in by_entry:
            print(f"validate.py: unknown entry point {entry!r} (known: {', '.join(ENTRIES)})", file=sys.stderr)
            return 2
        reason = check(by_entry[entry], path)
        if reason is None:
            print(f"{path}\tvalid")
        else:
            any_invalid = True
            print(f"{path}\tinvalid\t{reason}".replace("\n", " "))
    return 1 if any_invalid else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
