"""The listening sockets of a process tree, read from /proc (Linux): what `ss -ltunp` shows, for
the tests that check which interfaces a run's servers bind."""

from __future__ import annotations

import contextlib
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

TCP_LISTEN = "0A"
UDP_UNCONNECTED = "07"


@dataclass(frozen=True)
class Listener:
    """One listening socket: protocol ("tcp"/"udp"), bound address and port, and its owner."""

    proto: str
    address: str
    port: int
    pid: int
    name: str

    @property
    def loopback(self) -> bool:
        """Bound to 127.0.0.0/8 or ::1 (an IPv4-mapped ::ffff:127.x counts as 127.x)."""
        ip = ipaddress.ip_address(self.address)
        if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
            ip = ip.ipv4_mapped
        return ip.is_loopback

    def __str__(self) -> str:
        ip = ipaddress.ip_address(self.address)
        mapped = ip.ipv4_mapped if isinstance(ip, ipaddress.IPv6Address) else None
        host = f"[::ffff:{mapped}]" if mapped else f"[{ip}]" if ip.version == 6 else str(ip)
        return f"{self.proto} {host}:{self.port} ({self.name}, pid {self.pid})"


def process_tree(root: int) -> set[int]:
    """`root` and every live descendant of it (by /proc/PID/task/*/children)."""
    seen: set[int] = set()
    todo = [root]
    while todo:
        pid = todo.pop()
        if pid in seen:
            continue
        seen.add(pid)
        with contextlib.suppress(OSError):
            for task in os.listdir(f"/proc/{pid}/task"):
                with contextlib.suppress(OSError):
                    todo += [int(c) for c in Path(f"/proc/{pid}/task/{task}/children").read_text().split()]
    return seen


def _hex_address(text: str) -> tuple[str, int]:
    """/proc/net's "0100007F:1F90" (little-endian words) as ("127.0.0.1", 8080)."""
    host, port = text.split(":")
    raw = bytes.fromhex(host)
    words = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
    return str(ipaddress.ip_address(words)), int(port, 16)


def _socket_table(pid: int) -> dict[int, tuple[str, str, int]]:
    """Listening sockets of the network namespace of `pid`: inode -> (proto, address, port)."""
    table: dict[int, tuple[str, str, int]] = {}
    for proto, files, state in (("tcp", ("tcp", "tcp6"), TCP_LISTEN), ("udp", ("udp", "udp6"), UDP_UNCONNECTED)):
        for name in files:
            with contextlib.suppress(OSError):
                for line in Path(f"/proc/{pid}/net/{name}").read_text().splitlines()[1:]:
                    f = line.split()
                    if f[3] == state:
                        address, port = _hex_address(f[1])
                        table[int(f[9])] = (proto, address, port)
    return table


def _process_name(pid: int) -> str:
    """The process's name, or for a Python process the script or module it runs."""
    name = Path(f"/proc/{pid}/comm").read_text().strip()
    if name.startswith("python"):
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
        script = next((a for a in argv[1:] if a and not a.startswith("-")), "")
        if "-m" in argv:
            script = argv[argv.index("-m") + 1]
        name = f"python {Path(script).name}" if script else name
    return name


def listeners(pids: set[int]) -> list[Listener]:
    """Every listening TCP socket and bound, unconnected UDP socket held by a process in `pids`."""
    out: set[Listener] = set()
    tables: dict[str, dict[int, tuple[str, str, int]]] = {}
    for pid in pids:
        with contextlib.suppress(OSError):
            ns = os.readlink(f"/proc/{pid}/ns/net")
            table = tables.setdefault(ns, _socket_table(pid))
            name = _process_name(pid)
            for fd in os.listdir(f"/proc/{pid}/fd"):
                with contextlib.suppress(OSError):
                    link = os.readlink(f"/proc/{pid}/fd/{fd}")
                    if link.startswith("socket:["):
                        hit = table.get(int(link[8:-1]))
                        if hit is not None:
                            out.add(Listener(hit[0], hit[1], hit[2], pid, name))
    return sorted(out, key=lambda s: (s.name, s.proto, s.port))
