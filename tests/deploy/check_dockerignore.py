#!/usr/bin/env python3
"""The image's build context: deploy/Dockerfile.dockerignore (BuildKit) and .dockerignore (podman,
buildah, docker without BuildKit) list the same patterns, those patterns keep out what the stages
never copy (local build trees, .git, node_modules, test output), and the context they leave of
this checkout is printed with its size (the issue's bound: under 20 MB with a build folder)."""
import fnmatch
import os
import sys

root = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "..", "..")


def patterns(path):
    with open(path) as f:
        return [line.strip() for line in f if line.strip() and not line.startswith("#")]


buildkit = patterns(os.path.join(root, "deploy", "Dockerfile.dockerignore"))
classic = patterns(os.path.join(root, ".dockerignore"))
if buildkit != classic:
    sys.exit(f"the two ignore files differ: {buildkit} against {classic}")
for required in (".git", "build", "**/node_modules"):
    if required not in buildkit:
        sys.exit(f"{required} is not kept out of the build context")


def ignored(relative):
    parts = relative.split("/")
    for pattern in buildkit:
        bare = pattern[3:] if pattern.startswith("**/") else pattern
        # A pattern names a path from the root (or, with **/, at any depth) and all below it.
        for i in range(len(parts)):
            prefix = "/".join(parts[: i + 1])
            if fnmatch.fnmatch(prefix, pattern) or (pattern.startswith("**/") and fnmatch.fnmatch(parts[i], bare)):
                return True
    return False


total = 0
files = 0
for directory, subdirs, names in os.walk(root):
    relative_dir = os.path.relpath(directory, root)
    relative_dir = "" if relative_dir == "." else relative_dir + "/"
    subdirs[:] = [d for d in subdirs if not ignored(relative_dir + d)]
    for name in names:
        if not ignored(relative_dir + name):
            path = os.path.join(directory, name)
            if os.path.isfile(path) and not os.path.islink(path):
                total += os.path.getsize(path)
                files += 1
print(f"build context: {files} files, {total / 1e6:.1f} MB")
