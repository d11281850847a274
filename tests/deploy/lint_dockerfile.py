#!/usr/bin/env python3
"""Lints deploy/Dockerfile with dockerfile-utils (the linter of the Dockerfile language server,
installed by deploy/install-deps.sh): any error or warning fails. A copy with a misspelt
instruction must fail too, or the linter is not doing its work.

Usage: lint_dockerfile.py DOCKERFILE_UTILS DOCKERFILE
"""
import subprocess
import sys
import tempfile
from pathlib import Path


def lint(tool, dockerfile):
    result = subprocess.run([tool, "lint", str(dockerfile)], capture_output=True, text=True, timeout=120)
    return result.returncode, (result.stdout + result.stderr).strip()


def main():
    if len(sys.argv) != 3:
        print(__doc__)
        return 2
    tool, dockerfile = sys.argv[1], Path(sys.argv[2])
    if not Path(tool).exists():
        print(f"error: {tool} is absent: run deploy/install-deps.sh")
        return 1
    code, output = lint(tool, dockerfile)
    if code != 0 or output:
        print(f"error: {dockerfile}:\n{output}")
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        broken = Path(tmp) / "Dockerfile"
        broken.write_text(dockerfile.read_text().replace("\nUSER ", "\nUSR ", 1))
        code, output = lint(tool, broken)
        if code == 0 and not output:
            print("error: the linter accepted a Dockerfile with an unknown instruction")
            return 1
    print(f"lint_dockerfile: {dockerfile} clean")
    return 0


if __name__ == "__main__":
    sys.exit(main())
