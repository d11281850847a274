// apbr compare A B [--json]: RMSE, PSNR and max error between two images.
#include "cli_support.hpp"

#include "apbr/renderer/image.hpp"

#include <nlohmann/json.hpp>

#include <cstdio>
#include <memory>

namespace apbr::cli {

Command compareCommand() {
  return [](CLI::App& app) -> std::function<void()> {
    auto* sub = app.add_subcommand("compare", "Compare two images (RMSE, PSNR, max error)");
    auto a = std::make_shared<std::string>(), b = std::make_shared<std::string>();
    auto json = std::make_shared<bool>(false);
    sub->add_option("A", *a, "First image")->required();
    sub->add_option("B", *b, "Second image")->required();
    sub->add_flag("--json", *json, "Print JSON");
    return [=] {
      if (!sub->parsed()) return;
      const auto d = renderer::compareImages(renderer::readImage(*a), renderer::readImage(*b));
      if (*json) {
        nlohmann::json j = {{"rmse", d.rmse}, {"psnr_db", std::isinf(d.psnr) ? nlohmann::json("inf") : nlohmann::json(d.psnr)},
                            {"max_error", d.maxError}, {"differing_pixels", d.differingPixels}};
        std::printf("%s\n", j.dump(2).c_str());
      } else {
        std::printf("RMSE %.6g  PSNR %.2f dB  max %.6g  differing pixels %lld\n", d.rmse, d.psnr, d.maxError,
                    static_cast<long long>(d.differingPixels));
      }
    };
  };
}

} // namespace apbr::cli
