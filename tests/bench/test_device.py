"""The host's CPU as reports name it: the same model name can hide CPUs whose int8 speed and parity differ."""
import pytest

from ascsw.bench import device

# the first processor's block of /proc/cpuinfo, trimmed; a second block follows to show only the first is read
SAPPHIRE_RAPIDS = """processor\t: 0
vendor_id\t: GenuineIntel
cpu family\t: 6
model\t\t: 143
model name\t: Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz
flags\t\t: fpu sse2 avx avx2 avx512f avx512bw avx512_vnni avx512_bf16 amx_bf16 amx_tile amx_int8

processor\t: 1
cpu family\t: 99
model\t\t: 99
flags\t\t: fpu
"""
ZEN3 = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 1
model name\t: AMD EPYC
flags\t\t: fpu sse2 avx avx2 fma
"""
ORIN = """processor\t: 0
BogoMIPS\t: 62.50
Features\t: fp asimd evtstrm aes pmull sha1 sha2 crc32 atomics fphp asimdhp cpuid asimdrdm lrcpc dcpop asimddp
CPU part\t: 0xd42
"""


@pytest.mark.parametrize("text, cpu_id, isa", [
    (SAPPHIRE_RAPIDS, "family 6 model 143", "AVX2, AVX-512, AVX-512 VNNI, AVX-512 BF16, AMX"),
    (ZEN3, "family 25 model 1", "AVX2, no VNNI"),
    (ORIN, "", "NEON dot product"),
    ("", "", ""),
])
def test_the_cpu_is_named_by_its_family_and_int8_instruction_sets(monkeypatch, text, cpu_id, isa):
    monkeypatch.setattr(device, "_read", lambda path: text if path == "/proc/cpuinfo" else "")
    assert device.cpu_id() == cpu_id
    assert device.cpu_isa() == isa


def test_reports_label_the_host_with_what_is_known():
    assert device.host_label({"cpu": "AMD EPYC", "cpu_id": "family 25 model 1", "isa": "AVX2, no VNNI"}) == \
        "AMD EPYC (family 25 model 1; AVX2, no VNNI)"
    # a record written before these fields existed (a frontier JSON read back) keeps its old label
    assert device.host_label({"cpu": "Intel(R) Xeon(R) Processor"}) == "Intel(R) Xeon(R) Processor"
    assert device.host_label({"cpu": "Cortex", "cpu_id": "", "isa": "NEON dot product"}) == "Cortex (NEON dot product)"


def test_this_hosts_record_carries_them():
    info = device.host_info()
    assert info["cpu_id"] == device.cpu_id() and info["isa"] == device.cpu_isa()
