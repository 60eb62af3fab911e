"""tegrastats parsing on recorded lines in the formats of JetPack 6 (Orin) and JetPack 4 (TX1/TX2, Nano)."""
import pytest

from ascsw.bench.power import TegrastatsSampler, parse_line, summarize

# JetPack 6 / L4T 36 (Orin Nano): rails with units, the GPU clock in brackets
ORIN = [
    "12-15-2026 10:14:53 RAM 2462/7620MB (lfb 19x4MB) SWAP 0/3810MB (cached 0MB) CPU [12%@1728,8%@1728,5%@1728,"
    "3%@1728,0%@1728,1%@1728] EMC_FREQ 18%@3199 GR3D_FREQ 61%@[1020] NVENC off NVDEC off NVJPG off NVJPG1 off VIC off "
    "OFA off APE 200 cpu@51.2C soc2@49.3C soc0@49.9C gpu@50.1C tj@51.2C soc1@49.5C VDD_IN 9120mW/8860mW "
    "VDD_CPU_GPU_CV 3950mW/3720mW VDD_SOC 2010mW/1990mW",
    "12-15-2026 10:14:54 RAM 2463/7620MB (lfb 19x4MB) SWAP 0/3810MB (cached 0MB) CPU [14%@1728,9%@1728,5%@1728,"
    "2%@1728,0%@1728,1%@1728] EMC_FREQ 18%@3199 GR3D_FREQ 64%@[1020] NVENC off NVDEC off NVJPG off NVJPG1 off VIC off "
    "OFA off APE 200 cpu@51.4C soc2@49.3C soc0@50.0C gpu@50.2C tj@51.4C soc1@49.6C VDD_IN 9480mW/8960mW "
    "VDD_CPU_GPU_CV 4170mW/3810mW VDD_SOC 2030mW/2000mW",
]
# JetPack 4 / L4T 32: milliwatts without units, the GPU clock plain (the TX2 line of jetson_stats' tegrastats
# emulator, rbonghi/jetson_stats tests/tegrastats; TX1 boards print their rails the same X/Y way)
JP4 = [
    "RAM 4722/7844MB (lfb 1x512kB) CPU [55%@2035,14%@2034,27%@2034,55%@2035,47%@2035,45%@2035] SWAP 149/1024MB "
    "(cached 7MB) EMC_FREQ 2%@1866 GR3D_FREQ 40%@1300 APE 150 MTS fg 0% bg 0% BCPU@-45C MCPU@-45C GPU@-51C PLL@45C "
    "AO@47.5C Tboard@37C Tdiode@46.75C PMIC@100C thermal@46.4C VDD_IN 14025/14416 VDD_CPU 2209/2538 VDD_GPU 6854/6903 "
    "VDD_SOC 1371/1370 VDD_WIFI 19/19 NVENC 716 NVDEC 716 VDD_DDR 2702/2702",
    "RAM 4722/7844MB (lfb 1x512kB) CPU [50%@2035,10%@2034,20%@2034,50%@2035,40%@2035,41%@2035] SWAP 149/1024MB "
    "(cached 7MB) EMC_FREQ 2%@1866 GR3D_FREQ 55%@998 APE 150 VDD_IN 13025/14216 VDD_CPU 2109/2438 VDD_GPU 5854/6803",
]
NANO = ["RAM 1180/3965MB (lfb 1x2MB) SWAP 149/1024MB (cached 7MB) IRAM 0/252kB(lfb 252kB) CPU [30%@1036,33%@1036,"
        "28%@1036,26%@1036] EMC_FREQ 10%@1600 GR3D_FREQ 0%@76 NVENC 716 NVDEC 716 APE 25 PLL@57C CPU@60.5C PMIC@100C "
        "GPU@59C AO@65C thermal@59.75C POM_5V_IN 4520/4680 POM_5V_GPU 0/0 POM_5V_CPU 1078/1205"]


def test_orin_lines_with_units():
    s = parse_line(ORIN[0])
    assert s["rails_mw"] == {"VDD_IN": 9120, "VDD_CPU_GPU_CV": 3950, "VDD_SOC": 2010}
    assert s["gpu_mhz"] == [1020] and s["emc_mhz"] == 3199
    out = summarize(ORIN, fps=120.0)
    assert out["input_rail"] == "VDD_IN" and out["samples"] == 2
    assert out["rails"]["VDD_IN"]["mean_w"] == pytest.approx(9.30) and out["rails"]["VDD_IN"]["peak_w"] == pytest.approx(9.48)
    assert out["fps_per_watt"] == pytest.approx(120 / 9.30) and out["clocks_changed"] is False


def test_jetpack4_lines_without_units_and_a_clock_change():
    s = parse_line(JP4[0])
    assert s["rails_mw"]["VDD_IN"] == 14025 and s["rails_mw"]["VDD_GPU"] == 6854 and s["gpu_mhz"] == [1300]
    assert "NVENC" not in s["rails_mw"] and "PMIC" not in s["rails_mw"]
    out = summarize(JP4, fps=6.5)
    assert out["rails"]["VDD_CPU"]["mean_w"] == pytest.approx(2.159)
    assert out["clocks_changed"] is True and out["gpu_mhz_seen"] == [[998], [1300]]


def test_nano_rail_names_and_no_power():
    assert summarize(NANO)["input_rail"] == "POM_5V_IN"
    assert summarize(["RAM 1/2MB CPU [1%@102]"])["measured"] is False


def test_sampler_is_a_no_op_without_tegrastats(monkeypatch):
    monkeypatch.setattr("shutil.which", lambda name: None)
    with TegrastatsSampler() as s:
        pass
    assert s.lines == [] and not s.available()
