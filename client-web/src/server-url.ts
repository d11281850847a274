// Where the client finds its server: the page's own host (or ?server=ws://host:port/ws), with the
// page's ?token=... carried onto the WebSocket URL, because a browser cannot set an
// Authorization header on a WebSocket and the server takes the token as a query parameter too.

/** The parts of window.location the URLs are made from (a plain object in the unit tests). */
export interface PageLocation { protocol: string; host: string; search: string; }

/** The page's ?token=..., or null when it has none (an empty token is none). */
export function pageToken(search: string): string | null {
  const token = new URLSearchParams(search).get("token");
  return token ? token : null;
}

/** `url` with ?token= set (replacing one it had), or unchanged without a token. */
export function withToken(url: string, token: string | null): string {
  if (!token) return url;
  const u = new URL(url);
  u.searchParams.set("token", token);
  return u.href;
}

/** The WebSocket URL of the session: ?server= or the page's host at /ws, with the page's token. */
export function sessionUrl(page: PageLocation): string {
  const server = new URLSearchParams(page.search).get("server");
  const url = server ?? `${page.protocol === "https:" ? "wss:" : "ws:"}//${page.host}/ws`;
  return withToken(url, pageToken(page.search));
}

/** The URL as it may be shown or logged: any token replaced by "***". */
export function redactToken(url: string): string {
  try {
    const u = new URL(url);
    if (!u.searchParams.has("token")) return url;
    u.searchParams.set("token", "***");
    return u.href;
  } catch {
    return url.replace(/([?&]token=)[^&#]*/g, "$1***");
  }
}
