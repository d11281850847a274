// Camera JSON and camera-path scripts (config/cameras, `apbr render --camera/--script`): the
// parsers throw RequestError and nothing else; an accepted camera writes and reads back equal,
// and every frame of an accepted path can be computed.
#include "fuzz_support.hpp"

#include "apbr/renderer/errors.hpp"

#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/camera_path.hpp"

#include <nlohmann/json.hpp>

#include <algorithm>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace apbr::renderer;
  const auto text = apbr::fuzz::asText(data, size);
  const auto json = nlohmann::json::parse(text.begin(), text.end(), nullptr, /*allow_exceptions=*/false);
  if (json.is_discarded()) return 0;

  if (json.is_object() && json.contains("keyframes")) {
    try {
      const CameraPath path = cameraPathFromJson(json);
      // Frame count is the file's; a few frames spread over it exercise the interpolation
      // without making a huge "frames" value slow.
      const std::int64_t frames = path.frames;
      for (std::int64_t i : {std::int64_t{0}, frames / 2, frames - 1}) (void)path.frame(std::clamp<std::int64_t>(i, 0, frames - 1));
    } catch (const RequestError&) {
    }
    return 0;
  }

  Camera camera;
  try {
    camera = cameraFromJson(json);
  } catch (const RequestError&) {
    return 0;
  }
  Camera again;
  try {
    again = cameraFromJson(cameraToJson(camera));
  } catch (const RequestError& e) {
    std::fprintf(stderr, "%s\n", e.what());
    apbr::fuzz::fail("an accepted camera's JSON form does not read back");
  }
  if (cameraToJson(again) != cameraToJson(camera)) apbr::fuzz::fail("an accepted camera does not round-trip");
  return 0;
}
