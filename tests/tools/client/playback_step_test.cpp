// A client session follows the step the server's clock reached (protocol/README.md 5.5): after a
// playback that ran to its end the server rests at the last step, and a time message for that
// step changes nothing, so the server sends no frame for it. A client that still believed the
// step it asked for at the start waited for that frame until its timeout (the soak run found
// this: load-play sessions timed out after a pause that happened to land on the step asked next).
#include "test_support.hpp"

#include <gtest/gtest.h>

#include <fstream>

namespace apbr::test {
namespace {

std::string quoted(const std::filesystem::path& p) { return "'" + p.string() + "'"; }

TEST(ClientPlayback, ATimeMessageForTheStepThePlaybackEndedAtNeedsNoFrame) {
  TempDir dir;
  const auto roots = dir / "roots";
  std::filesystem::create_directories(roots);
  auto r = runCommand(apbrTool() + " synth --out " + quoted(roots / "flow.zarr") + " --dims 32,16,16 --steps 2");
  ASSERT_EQ(r.exitCode, 0) << r.output;
  {
    // Played once, not looping, at 50 steps a second: the server stops at step 1 and refines it
    // (two ensembles make it still at once). The quiet limit is long so that the wait ends at
    // that still frame, not at a pause between playing frames on a loaded machine.
    std::ofstream script(dir / "script.json");
    script << R"({"viewport": {"width": 32, "height": 32}, "frame_timeout_seconds": 30, "still_quiet_seconds": 120,
      "commands": [
        {"type": "render", "target_quality": {"ensembles": 2}},
        {"type": "time", "step": 0, "play": true, "rate": 50, "loop": false},
        {"type": "wait_until_still", "timeout_seconds": 120},
        {"type": "time", "step": 1},
        {"type": "time", "step": 0}]})";
  }
  // The server on a free port for this one session; its log next to the other test logs.
  const std::string run = R"sh(server="$1"; client="$2"; roots="$3"; dir="$4"; log="$5"
"$server" --port 0 --data-root "$roots" --log-level warn >"$dir/server.out" 2>"$log" & pid=$!
for _ in $(seq 600); do grep -q "listening on" "$dir/server.out" 2>/dev/null && break; sleep 0.1; done
port="$(sed -n 's#^listening on http://.*:\([0-9]*\)/$#\1#p' "$dir/server.out")"
[ -n "$port" ] || { echo "apbr-server did not start"; kill $pid; exit 99; }
"$client" --url "ws://127.0.0.1:$port/ws" --dataset flow --script "$dir/script.json" --out "$dir/frames"; rc=$?
kill $pid; wait $pid; exit $rc)sh";
  std::ofstream(dir / "run.sh") << run;
  r = runCommand("bash " + quoted(dir / "run.sh") + " " + quoted(APBR_TOOL_SERVER) + " " + quoted(APBR_TOOL_CLIENT) +
                 " " + quoted(roots) + " " + quoted(dir.path()) + " " +
                 quoted(testOutputDir() / "playback_step_test.server.log"));
  EXPECT_EQ(r.exitCode, 0) << r.output;
  EXPECT_EQ(r.output.find("timeout"), std::string::npos) << r.output;
}

} // namespace
} // namespace apbr::test
