// apbr: the command-line front end over the renderer library.
//   apbr synth | convert | info | render | compare  (apbr SUBCOMMAND --help for each)
// Every error ends the program with status 1 and one line naming the problem.
#include "cli_support.hpp"

#include "apbr/renderer/errors.hpp"

#include <spdlog/spdlog.h>

#include <cstdio>
#include <exception>

int main(int argc, char** argv) {
  CLI::App app{"apbr: adaptive particle-based volume rendering tools"};
  app.require_subcommand(1);
  spdlog::set_pattern("%v");
  std::vector<std::function<void()>> actions;
  for (const auto& command : {apbr::cli::synthCommand(), apbr::cli::convertCommand(), apbr::cli::infoCommand(),
                              apbr::cli::renderCommand(), apbr::cli::compareCommand()})
    actions.push_back(command(app));
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  try {
    for (auto& action : actions)
      if (action) action();
  } catch (const apbr::renderer::Error& e) {
    std::fprintf(stderr, "apbr: error: %s\n", e.what());
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "apbr: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
