#!/usr/bin/env python3
"""Keeps lsan.supp narrow: every suppression names a module of Mesa's GL stack or its LLVM
(the libraries that keep process-lifetime allocations), never a function or a library of ours,
and deploy/test.sh --asan passes the file to LeakSanitizer.

Usage: check_suppressions.py LSAN_SUPP DEPLOY_TEST_SH
"""
import re
import sys
from pathlib import Path

# Mesa's EGL vendor, its DRI/gallium drivers, glapi, and the LLVM that llvmpipe compiles shaders with.
ALLOWED = re.compile(r"^leak:(libEGL_mesa\.so|[a-z0-9_]+_dri\.so|libgallium[-.0-9a-z_]*|libglapi\.so|libLLVM-[0-9]+\.so)$")


def main():
    supp, test_sh = Path(sys.argv[1]), Path(sys.argv[2])
    problems = []
    entries = [line.strip() for line in supp.read_text().splitlines() if line.strip() and not line.startswith("#")]
    if not entries:
        problems.append(f"{supp}: no suppressions (delete the file and its use instead)")
    for entry in entries:
        if not ALLOWED.match(entry):
            problems.append(f"{supp}: '{entry}' is not one of Mesa's or LLVM's modules")
    script = test_sh.read_text()
    if "LSAN_OPTIONS" not in script or "tests/sanitizers/lsan.supp" not in script:
        problems.append(f"{test_sh}: LSAN_OPTIONS does not name tests/sanitizers/lsan.supp")
    for problem in problems:
        print("error:", problem)
    print(f"check_suppressions: {len(entries)} suppressions, {len(problems)} problems")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
