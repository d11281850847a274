#!/usr/bin/python3
"""CPU of an idle apbr-server session (issue 8, "an idle session costs ~0").

Starts the server on a free port with an empty data root, opens one WebSocket on /ws (a plain
RFC 6455 handshake over a socket: Debian's python3 has no WebSocket client), sends `hello`,
reads what the server answers for a second, then stays silent for --seconds while sampling the
server's user + system CPU time from /proc/PID/stat. Prints one line with the CPU used, as a
fraction of one core, with the connection open and idle; and the same with no connection.

    idle_session.py PATH/TO/apbr-server [--seconds 5]
"""
import base64
import json
import os
import select
import socket
import subprocess
import sys
import tempfile
import time


def cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    # Fields 14 and 15 of stat (utime, stime), counted after the command name's ")".
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def idle_fraction(pid, seconds):
    c0, t0 = cpu_seconds(pid), time.monotonic()
    time.sleep(seconds)
    return (cpu_seconds(pid) - c0) / (time.monotonic() - t0)


def text_frame(payload):
    """One masked text frame (clients must mask, RFC 6455 5.3)."""
    data = payload.encode()
    mask = os.urandom(4)
    header = bytes([0x81])
    if len(data) < 126:
        header += bytes([0x80 | len(data)])
    else:
        header += bytes([0x80 | 126]) + len(data).to_bytes(2, "big")
    return header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data))


def main(argv):
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    server = argv[1]
    seconds = float(argv[argv.index("--seconds") + 1]) if "--seconds" in argv else 5.0
    with tempfile.TemporaryDirectory() as root:
        proc = subprocess.Popen([server, "--port", "0", "--data-root", root], stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        try:
            line = proc.stdout.readline().strip()
            if not line.startswith("listening on http://"):
                print(f"idle_session.py: the server printed '{line}', not its address", file=sys.stderr)
                return 1
            host, port = line[len("listening on http://"):].rstrip("/").rsplit(":", 1)
            time.sleep(0.5)  # let start-up work settle before the baseline
            no_session = idle_fraction(proc.pid, seconds)

            sock = socket.create_connection((host, int(port)), timeout=10)
            key = base64.b64encode(os.urandom(16)).decode()
            sock.sendall((f"GET /ws HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                          f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
            response = sock.recv(4096).decode(errors="replace")
            if " 101 " not in response.split("\r\n", 1)[0]:
                print(f"idle_session.py: handshake refused: {response.splitlines()[0] if response else 'no answer'}",
                      file=sys.stderr)
                return 1
            sock.sendall(text_frame(json.dumps({"type": "hello", "id": 1, "protocol": 1,
                                                "viewport": {"width": 64, "height": 64}, "client": "idle_session.py"})))
            received, deadline = 0, time.monotonic() + 1.0
            while time.monotonic() < deadline:
                ready, _, _ = select.select([sock], [], [], 0.1)
                if ready:
                    chunk = sock.recv(65536)
                    if not chunk:
                        break
                    received += len(chunk)
            with_session = idle_fraction(proc.pid, seconds)
            # Anything the server sent while the client was silent (a frame would be work done).
            sock.setblocking(False)
            idle_bytes = 0
            try:
                while True:
                    chunk = sock.recv(65536)
                    if not chunk:
                        break
                    idle_bytes += len(chunk)
            except BlockingIOError:
                pass
            sock.close()
            print(f"apbr-server CPU over {seconds:g} s: {100 * with_session:.2f}% of one core with one idle WebSocket "
                  f"session ({received} bytes answered to hello, {idle_bytes} bytes sent while idle); "
                  f"{100 * no_session:.2f}% with no session")
            return 0
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()


if __name__ == "__main__":
    sys.exit(main(sys.argv))
