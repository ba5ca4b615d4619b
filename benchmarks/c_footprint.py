"""Flash and RAM of the generated C for a Cortex-M7, per shipped actor (arm-none-eabi-gcc and -size).

    python benchmarks/c_footprint.py [--opt -O2]

Each shipped actor is exported at its width (a fixed-point checkpoint at its own, a float one at 8
bits), its C compiled with `arm-none-eabi-gcc -mcpu=cortex-m7 -mthumb -mfpu=fpv5-d16
-mfloat-abi=hard` and the library's flags (warnings as errors), and measured with `arm-none-eabi-size`:
flash = text + data (code and the const weight tables), RAM = data + bss (the neuron state; no heap,
stack not counted).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # runnable from a checkout without installing

from lisan_deploy.exporters import build_netlist, spec_from_actor
from lisan_deploy.provenance import versions_line
from lisan_deploy.runtime.c_backend import CFLAGS
from lisan_deploy.runtime.c_codegen import generate_c
from lisan_deploy.training import checkpoint_fixed_point, load_actor

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ["hopper-lisan", "hopper-lisan-int8", "hopper-lisan-int4", "hopper-popsan", "popsan-halfcheetah-int8"]
ARM = ["arm-none-eabi-gcc", "-mcpu=cortex-m7", "-mthumb", "-mfpu=fpv5-d16", "-mfloat-abi=hard"]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--opt", default="-O2", help="optimisation flag for the Cortex-M7 build")
    args = p.parse_args()
    if shutil.which(ARM[0]) is None:
        raise SystemExit("arm-none-eabi-gcc is not installed (Debian: apt-get install gcc-arm-none-eabi)")
    version = subprocess.run([ARM[0], "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    print(versions_line())
    print(f"# {version}; {' '.join(ARM[1:])} {args.opt}")
    print(f"{'actor':<26}{'bits':>5}{'text':>9}{'data':>7}{'bss':>8}{'flash KiB':>11}{'RAM KiB':>9}")
    for name in SHIPPED:
        path = ROOT / "examples" / name / "actor.pt"
        actor, ckpt = load_actor(path)
        fp = checkpoint_fixed_point(ckpt, path)
        bits, shifts = (8, None) if fp is None else (fp.bits, fp.weight_shifts)
        net = build_netlist(spec_from_actor(actor), bits, {"preset": actor.config.preset, "env_id": ckpt["env_id"]},
                            weight_shifts=shifts)
        code = generate_c(net, net.to_dict()["content_hash"])
        with tempfile.TemporaryDirectory() as d:
            d = Path(d)
            (d / "lisan_actor.c").write_text(code.source)
            (d / "lisan_actor.h").write_text(code.header)
            flags = [f for f in CFLAGS if f != "-O3"]
            subprocess.run([*ARM, *flags, args.opt, "-c", "-o", str(d / "a.o"), str(d / "lisan_actor.c")], check=True)
            out = subprocess.run(["arm-none-eabi-size", str(d / "a.o")], capture_output=True, text=True,
                                 check=True).stdout.splitlines()[1].split()
        text, data, bss = (int(x) for x in out[:3])
        print(f"{name:<26}{bits:>5}{text:>9}{data:>7}{bss:>8}{(text + data) / 1024:>11.1f}{(data + bss) / 1024:>9.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
