#pragma once
// An HTTP reply as the routes make it, before the transport writes it (no Beast here).
#include <string>

namespace apbr::server {

struct HttpReply {
  int status = 200;
  std::string contentType = "text/plain; charset=utf-8";
  std::string body;
};

inline HttpReply textReply(int status, std::string body, std::string contentType = "text/plain; charset=utf-8") {
  return {status, std::move(contentType), std::move(body)};
}

} // namespace apbr::server
