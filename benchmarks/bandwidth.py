"""The memory bandwidth this machine gives a Taichi CPU kernel: the ceiling a step that streams
its fields cannot pass (issue 25, item 6: how far the engine is from the machine's limit).

Three kernels over float32 fields far larger than the caches (--mb each), at each thread count:
read (a sum of every element), write (a constant into every element) and copy (b = a, a read and a
write). Each is warmed up once (compile), then timed --repeats times with ti.sync before the clock
stops; the table gives the median and [min, max] in GB/s (10^9 bytes a second, counting the bytes
the kernel names: a copy moves 2 x --mb). Each thread count runs in a process of its own (one
ti.init each).

    python benchmarks/bandwidth.py [--threads 1 2] [--mb 512] [--repeats 7]
"""
import argparse
import json
import statistics
import subprocess
import sys
import time


def measure(threads: int, mb: int, repeats: int) -> dict:
    """{kernel: [GB/s of each repeat]} at `threads`."""
    import taichi as ti

    ti.init(arch=ti.cpu, cpu_max_num_threads=threads, log_level=ti.WARN, offline_cache=False)
    n = mb * 2**20 // 4
    a, b = ti.field(ti.f32, n), ti.field(ti.f32, n)
    total = ti.field(ti.f32, ())

    @ti.kernel
    def read():
        for k in range(n // 8):  # eight loads a pass in a tree of adds, so that the adds do not chain
            i = 8 * k
            total[None] += ((a[i] + a[i + 1]) + (a[i + 2] + a[i + 3])) + ((a[i + 4] + a[i + 5]) + (a[i + 6] + a[i + 7]))

    @ti.kernel
    def write(value: ti.f32):
        for i in range(n):
            a[i] = value

    @ti.kernel
    def copy():
        for i in range(n):
            b[i] = a[i]

    kernels = {"read": (read, 4 * n), "write": (lambda: write(1.0), 4 * n),
               "copy": (copy, 8 * n)}
    rates = {}
    for name, (run, nbytes) in kernels.items():
        run()
        ti.sync()
        rates[name] = []
        for _ in range(repeats):
            start = time.perf_counter()
            run()
            ti.sync()
            rates[name].append(nbytes / (time.perf_counter() - start) / 1e9)
    return rates


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--mb", type=int, default=512, help="MiB of each field")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(measure(args.child, args.mb, args.repeats)))
        return
    print(f"{'threads':>7} {'kernel':<6} {'GB/s':>6}  [min, max]   ({args.mb} MiB float32 fields, {args.repeats} repeats)")
    for threads in args.threads:
        out = subprocess.run([sys.executable, __file__, "--child", str(threads), "--mb", str(args.mb),
                              "--repeats", str(args.repeats)], capture_output=True, text=True, check=True).stdout
        rates = json.loads(out.strip().splitlines()[-1])
        for name, r in rates.items():
            print(f"{threads:>7} {name:<6} {statistics.median(r):>6.2f}  [{min(r):.2f}, {max(r):.2f}]")


if __name__ == "__main__":
    main()
