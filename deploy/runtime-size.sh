#!/usr/bin/env bash
# What the container's runtime stage installs, measured from the Debian archive without building
# the image: the packages deploy/Dockerfile's runtime stage names, their dependency closure
# (Depends and Pre-Depends, no Recommends, as --no-install-recommends installs), its installed
# size, and the largest packages; with --without PACKAGE (repeatable) the same for the list less
# those packages, to see what one of them costs, and with --with PACKAGE (repeatable) the list plus
# those, to see what a replacement would cost (--without libopenimageio2.4 --with libpng16-16). Where a dependency has alternatives (the BLAS
# libraries OpenCV may load), apt installs one: the closure keeps the first of each group only.
# The slim base adds about 75 MB. Needs apt's package lists (apt-get update); reads nothing else.
# Usage: deploy/runtime-size.sh [--top N] [--without PACKAGE]... [--with PACKAGE]...
set -euo pipefail
cd "$(dirname "$0")/.."
top=25
without=()
with=()
while [ $# -gt 0 ]; do
  case "$1" in
  --top) top="$2"; shift 2 ;;
  --without) without+=("$2"); shift 2 ;;
  --with) with+=("$2"); shift 2 ;;
  *) echo "runtime-size.sh: unknown option '$1' (known: --top N, --without PACKAGE, --with PACKAGE)" >&2; exit 2 ;;
  esac
done

# The runtime stage's apt-get install list: the words after --no-install-recommends up to the
# first line that does not end in a backslash continuation of package names.
mapfile -t packages < <(awk '
  /^FROM .* AS runtime/ { stage = 1; next }
  /^FROM / { stage = 0 }
  stage && /--no-install-recommends/ { listing = 1; sub(/.*--no-install-recommends/, "") }
  stage && listing {
    line = $0; sub(/&&.*/, "", line); gsub(/\\/, "", line)
    n = split(line, words, /[ \t]+/)
    for (i = 1; i <= n; i++) if (words[i] ~ /^[a-z0-9][a-z0-9.+-]+$/) print words[i]
    if ($0 ~ /&&/) listing = 0
  }' deploy/Dockerfile)
if [ ${#packages[@]} -eq 0 ]; then echo "runtime-size.sh: no runtime package list found in deploy/Dockerfile" >&2; exit 1; fi
for drop in "${without[@]}"; do
  kept=()
  for p in "${packages[@]}"; do [ "$p" = "$drop" ] || kept+=("$p"); done
  if [ ${#kept[@]} -eq ${#packages[@]} ]; then echo "runtime-size.sh: '$drop' is not in the runtime list" >&2; exit 2; fi
  packages=("${kept[@]}")
done
packages+=("${with[@]}")

python3 - "$top" "${packages[@]}" <<'EOF'
import subprocess, sys

top, roots = int(sys.argv[1]), sys.argv[2:]

def show(names):
    """Installed-Size (KiB) and the first alternative of each Depends / Pre-Depends group."""
    out = subprocess.run(["apt-cache", "show", "--no-all-versions", *names], capture_output=True, text=True).stdout
    info = {}
    for stanza in out.split("\n\n"):
        fields, key = {}, None
        for line in stanza.splitlines():
            if line.startswith(" ") and key:
                fields[key] += " " + line.strip()
            elif ":" in line:
                key, _, value = line.partition(":")
                fields[key] = value.strip()
        if "Package" not in fields:
            continue
        deps = []
        for field in ("Pre-Depends", "Depends"):
            for group in filter(None, (g.strip() for g in fields.get(field, "").split(","))):
                first = group.split("|")[0].strip().split(" ")[0].split(":")[0]
                deps.append(first)
        info[fields["Package"]] = (int(fields.get("Installed-Size", "0")), deps)
    return info

def provider(name):
    """A virtual package's first provider (apt picks one), or None."""
    out = subprocess.run(["apt-cache", "showpkg", name], capture_output=True, text=True).stdout
    lines = out.split("Reverse Provides:")[-1].strip().splitlines()
    return lines[0].split(" ")[0] if lines and lines[0].strip() else None

seen, sizes, queue = set(), {}, list(roots)
while queue:
    batch = [n for n in dict.fromkeys(queue) if n not in seen]
    queue = []
    if not batch:
        break
    seen.update(batch)
    info = show(batch)
    for name in batch:
        if name not in info:
            real = provider(name)
            if real and real not in seen:
                queue.append(real)
            continue
        size, deps = info[name]
        sizes[name] = size
        queue.extend(d for d in deps if d not in seen)

total = sum(sizes.values())
print(f"runtime stage: {len(roots)} packages named, {len(sizes)} installed, {total / 1024:.0f} MB installed size")
for name, size in sorted(sizes.items(), key=lambda kv: -kv[1])[:top]:
    print(f"{size / 1024:8.1f} MB  {name}")
EOF
