#!/usr/bin/env python3
"""Flash and static RAM of an ARM ELF from its section headers (no binutils needed).

flash = .vector_table + .text + .rodata + .data (the .data image is stored in flash)
ram   = .data + .bss + .uninit (static RAM; the stack comes on top, measured at run time)
"""
import struct
import sys


def sections(path):
    b = open(path, "rb").read()
    assert b[:4] == b"\x7fELF" and b[4] == 1 and b[5] == 1, "32-bit little-endian ELF expected"
    shoff, = struct.unpack_from("<I", b, 0x20)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", b, 0x2E)
    hdr = [struct.unpack_from("<IIIIIIIIII", b, shoff + i * shentsize) for i in range(shnum)]
    stroff = hdr[shstrndx][4]
    out = {}
    for h in hdr:
        name = b[stroff + h[0]: b.index(b"\0", stroff + h[0])].decode()
        out[name] = h[5]
    return out


s = sections(sys.argv[1])
g = lambda n: s.get(n, 0)
flash = g(".vector_table") + g(".text") + g(".rodata") + g(".data")
ram = g(".data") + g(".bss") + g(".uninit")
print(f"size: .text {g('.text')} B, .rodata {g('.rodata')} B, .data {g('.data')} B, "
      f".bss {g('.bss')} B, .uninit {g('.uninit')} B")
print(f"size: flash {flash} B ({flash / 1024:.1f} KiB), static RAM {ram} B")
