#!/usr/bin/env python3
"""Checks that the runtime stage of deploy/Dockerfile installs what the built binaries load.

The build stage and this machine are both Debian 12, so the packages that hold the libraries
here are the ones the image needs:
  - every library a binary names itself (ELF NEEDED) comes from a package the runtime stage
    lists by name;
  - every library ldd resolves (the whole closure) comes from a listed package or from one of
    their dependencies, as apt would install them;
  - the EGL vendor and DRI driver that GLVND and Mesa load at run time (invisible to ldd) are
    listed: without them the image has no llvmpipe.

Usage: check_image_libraries.py [--expect-missing PACKAGE] DOCKERFILE BINARY...
  --expect-missing: the check of the check: PACKAGE is struck from the list, and the run passes
  only if a problem then names it.
"""
import re
import subprocess
import sys
from pathlib import Path

BEGIN, END = "# apbr-runtime-packages-begin", "# apbr-runtime-packages-end"
# Loaded with dlopen by libglvnd and Mesa: the EGL vendor manifest and the software rasterizer.
RUNTIME_FILES = ["/usr/share/glvnd/egl_vendor.d/50_mesa.json"]
RUNTIME_GLOBS = ["/usr/lib/*/dri/swrast_dri.so"]


def run(*command):
    return subprocess.run(command, capture_output=True, text=True, check=True).stdout


def listed_packages(dockerfile):
    text = Path(dockerfile).read_text()
    if BEGIN not in text or END not in text:
        sys.exit(f"{dockerfile}: the markers {BEGIN} / {END} around the runtime packages are missing")
    block = text[text.index(BEGIN):text.index(END)]
    match = re.search(r"apt-get install([^&]*)", block)
    if not match:
        sys.exit(f"{dockerfile}: no 'apt-get install' between the markers")
    words = match.group(1).replace("\\\n", " ").split()
    return {w for w in words if not w.startswith("-")}


_owners = None


def owners():
    """path -> package from dpkg's file lists (one read; `dpkg -S` per file is far slower)."""
    global _owners
    if _owners is None:
        _owners = {}
        for listing in Path("/var/lib/dpkg/info").glob("*.list"):
            package = listing.name[:-len(".list")].split(":")[0]
            for line in listing.read_text(errors="replace").splitlines():
                _owners.setdefault(line, package)
    return _owners


def package_of(path):
    """The Debian package that owns `path`, trying the merged-/usr spellings as dpkg knows them."""
    real = str(Path(path).resolve())
    candidates = {path, real}
    for p in list(candidates):
        if p.startswith("/usr/lib/"):
            candidates.add(p[len("/usr"):])
        elif p.startswith("/lib/"):
            candidates.add("/usr" + p)
    for candidate in sorted(candidates):
        if candidate in owners():
            return owners()[candidate]
    return None


def dependency_closure(roots):
    """Installed packages reachable from `roots` through Depends and Pre-Depends."""
    table = run("dpkg-query", "-W", "-f=${Package}\t${Depends}, ${Pre-Depends}\t${Provides}\n")
    depends, providers = {}, {}
    for line in table.splitlines():
        name, deps, provides = (line.split("\t") + ["", ""])[:3]
        depends[name] = deps
        for provided in provides.split(","):
            provided = provided.strip().split(" ")[0]
            if provided:
                providers.setdefault(provided, set()).add(name)
    seen, todo = set(), list(roots)
    while todo:
        package = todo.pop()
        if package in seen:
            continue
        seen.add(package)
        for clause in depends.get(package, "").split(","):
            # An alternative "a | b": whichever is installed here is the one apt picks in the
            # same release.
            for alternative in clause.split("|"):
                name = alternative.strip().split(" ")[0].split(":")[0]
                if not name:
                    continue
                for candidate in [name] + sorted(providers.get(name, ())):
                    if candidate in depends:
                        todo.append(candidate)
    return seen


def needed(binary):
    return re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", run("readelf", "-d", binary))


def resolved(binary):
    """soname -> path for every library ldd resolves; 'not found' is an error of its own."""
    libraries = {}
    for line in run("ldd", binary).splitlines():
        match = re.match(r"\s*(\S+) => (\S+)", line)
        if match:
            libraries[match.group(1)] = match.group(2)
        elif re.match(r"\s*/\S*ld-linux", line):
            path = line.split()[0]
            libraries[Path(path).name] = path
    return libraries


def main():
    args = sys.argv[1:]
    struck = None
    if args[:1] == ["--expect-missing"] and len(args) > 1:
        struck, args = args[1], args[2:]
    if len(args) < 2:
        print(__doc__)
        return 2
    dockerfile, binaries = args[0], args[1:]
    listed = listed_packages(dockerfile)
    if struck:
        if struck not in listed:
            sys.exit(f"--expect-missing {struck}: the runtime stage does not list it")
        listed.discard(struck)
    closure = dependency_closure(listed)
    problems = []
    for binary in binaries:
        libraries = resolved(binary)
        for soname, path in sorted(libraries.items()):
            if path == "not":
                problems.append(f"{binary}: {soname} is not found on this machine")
                continue
            package = package_of(path)
            if package is None:
                problems.append(f"{binary}: {path} belongs to no Debian package (built by hand?)")
            elif package not in closure:
                problems.append(f"{binary}: {soname} ({package}) is neither listed nor a dependency of a "
                                f"listed package")
        for soname in needed(binary):
            path = libraries.get(soname)
            package = package_of(path) if path else None
            if package and package not in listed:
                problems.append(f"{binary}: links {soname} from {package}, which the runtime stage does not list")
        print(f"{binary}: {len(libraries)} libraries, {len(needed(binary))} linked directly")
    runtime_paths = list(RUNTIME_FILES)
    for pattern in RUNTIME_GLOBS:
        runtime_paths += [str(p) for p in Path("/").glob(pattern.lstrip("/"))]
    if len(runtime_paths) < len(RUNTIME_FILES) + len(RUNTIME_GLOBS):
        problems.append(f"Mesa's EGL vendor or llvmpipe driver is absent here: looked for {RUNTIME_FILES + RUNTIME_GLOBS}")
    for path in runtime_paths:
        package = package_of(path)
        if package not in listed:
            problems.append(f"{path} (loaded at run time) comes from {package}, which the runtime stage does not list")
    unused = sorted(p for p in listed if subprocess.run(["dpkg-query", "-W", p], capture_output=True).returncode)
    for package in unused:
        problems.append(f"the runtime stage lists {package}, which is no Debian 12 package installed here")
    for problem in problems:
        print("error:", problem)
    print(f"check_image_libraries: {len(listed)} packages listed, {len(problems)} problems")
    if struck:
        caught = any(struck in problem for problem in problems)
        print(f"check_image_libraries: without {struck}: {'caught' if caught else 'NOT caught'}")
        return 0 if caught else 1
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
