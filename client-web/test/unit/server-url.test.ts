// The session URL: the page's host or ?server=, with the page's token carried on as ?token= (a
// browser cannot send an Authorization header on a WebSocket), and never shown in the clear.
import assert from "node:assert/strict";
import { test } from "node:test";
import { refusesReconnect } from "../../src/connection.js";
import { pageToken, redactToken, sessionUrl, withToken } from "../../src/server-url.js";

test("the session URL is the page's host at /ws, wss for an https page", () => {
  assert.equal(sessionUrl({ protocol: "http:", host: "127.0.0.1:8080", search: "" }), "ws://127.0.0.1:8080/ws");
  assert.equal(sessionUrl({ protocol: "https:", host: "viz.example.org", search: "?dataset=brain" }), "wss://viz.example.org/ws");
});

test("the page's token goes onto the WebSocket URL, percent-encoded", () => {
  const url = sessionUrl({ protocol: "https:", host: "viz.example.org", search: "?dataset=brain&token=0123456789abcdef" });
  assert.equal(url, "wss://viz.example.org/ws?token=0123456789abcdef");
  const odd = new URL(sessionUrl({ protocol: "http:", host: "h:1", search: "?token=a%2Bb%26c%3Dd%25" }));
  assert.equal(odd.searchParams.get("token"), "a+b&c=d%");
  assert.equal(odd.search, "?token=a%2Bb%26c%3Dd%25");
});

test("?server= is used as given, with the token added or replacing its own", () => {
  assert.equal(sessionUrl({ protocol: "http:", host: "page:80", search: "?server=ws://other:9000/ws" }), "ws://other:9000/ws");
  assert.equal(sessionUrl({ protocol: "http:", host: "page:80", search: `?server=${encodeURIComponent("ws://other:9000/ws?x=1")}&token=secret-token-0123` }),
               "ws://other:9000/ws?x=1&token=secret-token-0123");
  assert.equal(withToken("ws://other/ws?token=old", "new-token-0123456"), "ws://other/ws?token=new-token-0123456");
});

test("no token or an empty one leaves the URL alone", () => {
  assert.equal(pageToken(""), null);
  assert.equal(pageToken("?token="), null);
  assert.equal(withToken("ws://h/ws", null), "ws://h/ws");
  assert.equal(sessionUrl({ protocol: "http:", host: "h", search: "?token=" }), "ws://h/ws");
});

test("the token is never shown", () => {
  assert.equal(redactToken("wss://viz.example.org/ws?token=0123456789abcdef"), "wss://viz.example.org/ws?token=***");
  assert.equal(redactToken("ws://h/ws?x=1&token=s3cret&y=2"), "ws://h/ws?x=1&token=***&y=2");
  assert.equal(redactToken("ws://h/ws"), "ws://h/ws");
  assert.equal(redactToken("not a url ?token=s3cret"), "not a url ?token=***");
});

test("a refused token or origin stops the reconnection, a shutdown does not", () => {
  for (const code of ["unauthorized", "origin_not_allowed", "server_full", "version_mismatch"]) assert.ok(refusesReconnect(code), code);
  for (const code of ["shutting_down", "idle_timeout", "internal"]) assert.ok(!refusesReconnect(code), code);
});
