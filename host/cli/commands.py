"""The `tvude` command: the one place that knows every folder of the project.

Errors in what the user gave (a URDF, a config, an option) print one line and exit with
status 2, and so does every other kind of TvudeError (the link, the rig, the firmware, an
output, the toolchain: codegen/errors.py); nothing half-written is left behind.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from tvude.codegen.errors import ModelError, OutputError, TvudeError
from tvude.codegen.names import CONTROLLERS, CORIOLIS, PRECISIONS, REPORT_ORDER


def _add_robot_args(p: argparse.ArgumentParser, positional: bool = False) -> None:
    if positional:
        p.add_argument("urdf", nargs="?", default=None, help="URDF file (default: the shipped arm)")
    else:
        p.add_argument("--robot", dest="urdf", default=None, help="URDF file (default arm)")
    p.add_argument("--config", default=None, help="TOML drive config (default: beside the URDF)")
    p.add_argument("--base", default=None, help="base link (default: the URDF's root)")
    p.add_argument("--tip", default=None, help="tip link (default: the deepest revolute link)")


def _robot(args: argparse.Namespace):
    from tvude.codegen.model import load_robot

    return load_robot(args.urdf, base_link=args.base, tip_link=args.tip, config=args.config)


def cmd_model_info(args: argparse.Namespace) -> int:
    from .model_info import render

    print(render(_robot(args), payload=args.payload))
    return 0


def _stability(args: argparse.Namespace, robot):
    from tvude.codegen.gains import stability_settings

    return stability_settings(robot, rate=args.rate, delay=args.delay_steps,
                              margin=args.margin)


def _add_new_folder(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder (created; must not exist or "
                   "be empty)")


def _add_model_command(p: argparse.ArgumentParser, func) -> None:
    """The robot's and the stability bound's options of a command that builds from the model,
    and the function that runs it."""
    _add_robot_args(p)
    _add_stability_args(p)
    p.set_defaults(func=func)


def _add_stability_args(p: argparse.ArgumentParser, rate_default: float | None = None) -> None:
    p.add_argument("--rate", type=float, default=rate_default,
                   help="control rate, Hz (default: the config's, else 1000)")
    p.add_argument("--delay-steps", type=int, default=None,
                   help="samples between the encoder and the torque (default: the config's "
                   "[stability] delay_steps, else 1)")
    p.add_argument("--margin", type=float, default=None,
                   help="fraction of the loop's critical γ_c the gains may use (default: the "
                   "config's, else 0.5)")


def cmd_codegen(args: argparse.Namespace) -> int:
    from tvude.codegen.bus import bus_definition
    from tvude.codegen.core import generate_core
    from tvude.codegen.gains import controller_gains
    from tvude.firmware.usermod import install_usermod

    robot = _robot(args)
    stab = _stability(args, robot)
    bus = bus_definition(robot, stab.rate)  # checks the bus load before any generation
    params = controller_gains(robot, stab)
    manifest = generate_core(robot, params, args.out, precision=args.precision,
                             extra=install_usermod, coriolis=args.coriolis,
                             gain_form=stab.gain_form, bus=bus)
    ops = manifest["operations"]
    fp = manifest["footprint"] or {}
    print(f"wrote {args.out}: {robot.name}, {robot.n} joints, {args.precision} precision, "
          f"{args.coriolis} Coriolis factorisation, {stab.gain_form} gain, {stab.rate:g} Hz, "
          f"gains safe for {stab.delay} steps of delay")
    print(f"  steps: tvude {ops['tvude_step']}, ude {ops['ude_step']}, pd {ops['pd_step']} ops;"
          f" RAM {manifest['ram_bytes']} B" +
          (f"; flash {fp['flash_bytes']} B (Cortex-M7, -O2)" if fp.get("flash_bytes") else ""))
    print(f"  bus: {bus.n_buses} × {bus.bitrate / 1e3:g} kbit/s at {bus.rate:g} Hz, load " +
          ", ".join(f"{100 * b.utilisation:.1f} %" for b in bus.loads()) +
          f" (limit {100 * bus.max_utilisation:g} %); {args.out}/bus/tvude_bus.dbc")
    return 0


def cmd_fmu(args: argparse.Namespace) -> int:
    from tvude.fmu.package import build_fmu
    from tvude.fmu.plant import plant_values

    robot = _robot(args)
    out = build_fmu(robot, args.out, plant_values(robot))
    print(f"wrote {out}: FMI 2.0 co-simulation, the true {robot.name} "
          f"({robot.n} joints), {out.stat().st_size // 1024} KiB")
    return 0


def cmd_gains(args: argparse.Namespace) -> int:
    from tvude.codegen.gains import check_gains, controller_gains, derive_gains
    from tvude.codegen.params import controller_params

    from .gains_report import render, write_toml

    robot = _robot(args)
    stab = _stability(args, robot)
    if args.gains_command == "derive":
        p = derive_gains(robot, stab, controller_params(robot))
        write_toml(args.out, robot, p, stab)
        print(render(robot, p, check_gains(robot, p, stab, per_joint=True)))
        print(f"wrote {args.out}")
        return 0
    try:
        p = controller_gains(robot, stab)
    except ModelError as exc:
        if not str(exc).startswith("unsafe"):
            raise
        p = controller_params(robot)
        p["T"] = stab.T
    report = check_gains(robot, p, stab, per_joint=True)
    print(render(robot, p, report))
    line = report.failure()
    if line:
        print(f"tvude: error: {line}", file=sys.stderr)
        return 1
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from tvude.host.report.metrics import markdown_table, metrics
    from tvude.host.sim.bench import SCENARIOS, Settings
    from tvude.host.study.experiments import run_experiment
    from tvude.host.study.figures import all_figures, write_tables

    from .progress import Progress

    runner = None
    if args.via == "sil":
        from functools import partial

        from tvude.host.rig.firmware_rig import firmware_command, run_sil

        if not args.firmware:
            raise ModelError("--via sil needs the firmware's command line: --firmware "
                             "'MICROPYTHON main.py' (built by `tvude firmware build --board unix`)")
        runner = partial(run_sil, firmware_cmd=firmware_command(args.firmware),
                         port=args.bus_port)
    scenarios = list(SCENARIOS) if args.scenario == "all" else [args.scenario]
    controllers = [c.strip() for c in args.controller.split(",") if c.strip()]
    settings = Settings(rate=args.rate, payload=args.payload, release_at=args.release_at,
                        duration=args.duration, delay_steps=args.delay_steps,
                        margin=args.margin, ude_gain=args.ude_gain)
    robot = _robot(args)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out}: cannot write here: {exc.strerror or exc}") from None
    exp = run_experiment(robot, scenarios, controllers, settings, out / "build", Progress(),
                         announce=lambda line: print(line, file=sys.stderr), runner=runner)
    for m in exp.ik_messages:
        print(f"  IK: {m}", file=sys.stderr)
    result = metrics(exp)
    joints = [robot.joint_names[i] for i in exp.settings.joints]
    table = markdown_table(result, joints)
    (out / "metrics.md").write_text("# Metrics\n" + table)
    (out / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    figures = all_figures(exp, out)
    tables = write_tables(exp, out)
    print(table)
    print("figures: " + ", ".join(str(p) for p in figures))
    print("signals: " + ", ".join(str(p) for p in tables) + f"; metrics: {out / 'metrics.json'}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from tvude.host.sim.bench import Settings
    from tvude.host.study.sweep import Study, design, gain_values, run_sweep, to_table
    from tvude.host.study.sweep_report import figures, markdown, summary

    from .progress import Progress

    controllers = tuple(c.strip() for c in args.controller.split(",") if c.strip())
    for c in controllers:
        if c not in REPORT_ORDER:
            raise ModelError(f"unknown controller '{c}' (known: {', '.join(REPORT_ORDER)})")
    vary = None if args.vary is None else [v.strip() for v in args.vary.split(",") if v.strip()]

    def resolve(path):
        return None if path is None else str(Path(path).resolve())

    study = Study(args.scenario, resolve(args.urdf), resolve(args.config), args.base, args.tip,
                  controllers, Settings(duration=args.duration))
    _robot(args)  # the model and its config load here before any worker starts
    samples = design(study, args.samples, args.seed, plants=args.plants, kind=args.design,
                     vary=vary, levels=args.levels)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out}: cannot write here: {exc.strerror or exc}") from None
    if args.workers is not None and args.workers < 1:
        raise ModelError(f"--workers {args.workers}: must be at least 1")
    print(f"tvude sweep: {args.scenario}, {len(samples)} samples ({args.design}, seed "
          f"{args.seed}) × {', '.join(controllers)}", file=sys.stderr)
    result = run_sweep(study, samples, scheduler=args.scheduler, workers=args.workers,
                       chunk=args.chunk, serial=args.serial, progress=Progress())
    rows = result.rows
    import pyarrow.parquet as pq

    pq.write_table(to_table(rows), out / "sweep.parquet")
    summ = summary(rows, controllers, args.scenario)
    header = (f"{len(samples)} samples ({args.design} design, seed {args.seed}) × "
              f"{len(controllers)} controllers, {result.where}: {result.seconds:.1f} s "
              f"({result.seconds / len(samples):.3f} s a sample). Factors varied: "
              f"{', '.join(summ['varied']) or 'none'} (host/study/sweep.py FACTORS).")
    by_id = {s["sample"]: s for s in samples}
    gains = {c: gain_values(study, by_id[r["sample"]])[c]
             for c, r in summ["recommended"].items() if r is not None}
    (out / "report.md").write_text(markdown(rows, controllers, args.scenario, summ, header,
                                            gains))
    plots = figures(rows, controllers, summ, out)
    doc = {"scenario": args.scenario, "samples": len(samples), "seed": args.seed,
           "design": args.design, "where": result.where, "workers": result.workers,
           "seconds": result.seconds, "recommended_gains": gains, **summ}
    text = json.dumps(doc, indent=2) + "\n"
    (out / "summary.json").write_text(text)
    if args.json:
        Path(args.json).write_text(text)
    print((out / "report.md").read_text())
    print(f"table: {out / 'sweep.parquet'}; figures: {', '.join(str(p) for p in plots)}; "
          f"report: {out / 'report.md'}")
    return 0
def cmd_faults(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tvude.host.rig.firmware_rig import firmware_command
    from tvude.host.sim.bench import Settings
    from tvude.host.study.fault_matrix import run_matrix
    from tvude.host.study.fault_report import markdown, write_outputs

    from .progress import Progress

    if args.via != "sil":
        raise ModelError("tvude faults runs through the rig: --via sil (the firmware's "
                         "watchdog and the bus are what most faults test)")
    robot = _robot(args)
    controllers = [c.strip() for c in args.controller.split(",") if c.strip()]
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad:
        raise ModelError(f"--controller {bad[0]}: choose from {', '.join(CONTROLLERS)}")
    out = Path(args.out)
    if args.firmware:
        cmd = firmware_command(args.firmware)
    else:   # the unix firmware of this arm, rate and delay, built once into the output folder
        from tvude.codegen.bus import bus_definition
        from tvude.codegen.gains import controller_gains
        from tvude.firmware.build import build_firmware

        stab = _stability(args, robot)
        fw_dir = out / "build" / "firmware"
        exe = fw_dir / "micropython"
        if not exe.is_file():
            print(f"tvude faults: building the unix firmware into {fw_dir} ...", file=sys.stderr)
            build_firmware(robot, controller_gains(robot, stab), "unix", fw_dir,
                           bus=bus_definition(robot, stab.rate), gain_form=stab.gain_form,
                           stability=stab)
        cmd = [str(exe), "-m", "main"]
    names = [x.strip() for x in args.fault.split(",")] if args.fault else None
    settings = Settings(rate=args.rate, delay_steps=args.delay_steps, margin=args.margin)
    cells, meta = run_matrix(robot, controllers, settings, out / "build", cmd, names,
                                    progress=Progress(),
                                    announce=lambda line: print(line, file=sys.stderr))
    written = write_outputs(cells, meta, out, args.json)
    print(markdown(cells, meta))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0 if all(c.ok for c in cells) else 1


def cmd_firmware_build(args: argparse.Namespace) -> int:
    from tvude.codegen.bus import bus_definition
    from tvude.codegen.gains import controller_gains
    from tvude.firmware.build import build_firmware

    robot = _robot(args)
    stab = _stability(args, robot)
    params = controller_gains(robot, stab)  # safe for this rate and delay
    bus = bus_definition(robot, stab.rate)  # checks the bus load before any build
    outputs = build_firmware(robot, params, args.board, args.out, bus=bus,
                             gain_form=stab.gain_form, stability=stab)
    print(f"wrote {', '.join(str(p) for p in outputs.values())}: {args.board} firmware, "
          f"{robot.name} ({robot.n} joints)")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tvude.host.report.metrics import markdown_table
    from tvude.host.run.control_script import RunOptions, execute

    if args.sil and args.link:
        raise ModelError("--sil and --link: choose one (--sil starts the rig; --link is an arm)")
    robot = _robot(args)
    opts = RunOptions(task=args.task, controller=args.controller, link=args.link,
                      can=args.can, key=args.key, out=Path(args.out),
                      json=Path(args.json) if args.json else None, timeout=args.timeout)
    result = execute(robot, opts)
    task = next(iter(result.metrics["scenarios"]))
    shown = list(result.metrics["scenarios"][task][args.controller]["joints"])
    if shown:
        print(markdown_table(result.metrics, shown))
    print("outputs: " + ", ".join(str(p) for p in result.outputs.values()))
    if result.trip is not None:
        print(f"tvude run: stopped by the {result.trip.watch} watch ({result.trip.reaction}): "
              f"{result.trip.cause}", file=sys.stderr)
        return 3
    return 130 if result.status == "interrupted" else 0


def cmd_key_new(args: argparse.Namespace) -> int:
    from tvude.host.wire.link import new_key

    path = new_key(args.file)
    print(f"wrote {path}: a new MAVLink signing key (mode 0600); give it to the firmware and "
          "the hosts that talk to it (docs/link.md)")
    return 0


def _sil_firmware(robot, args: argparse.Namespace, work: str) -> list[str]:
    """The unix firmware for the robot and rate, built into `work` (incremental: seconds once
    MicroPython's objects are built). Its telemetry goes out at the Teensy's decimation, as a
    real arm's link carries it: a Python host cannot decode three messages every 1 ms."""
    from pathlib import Path

    from tvude.codegen.bus import bus_definition
    from tvude.codegen.gains import controller_gains
    from tvude.firmware.build import TELEMETRY_DECIMATION, build_firmware

    stab = _stability(args, robot)
    params = controller_gains(robot, stab)
    out = Path(work) / "firmware"
    build_firmware(robot, params, "unix", out, bus=bus_definition(robot, stab.rate),
                   gain_form=stab.gain_form, stability=stab,
                   telemetry_decimation=TELEMETRY_DECIMATION["teensy41"])
    return [str(out / "micropython"), "-m", "main"]


def cmd_sil(args: argparse.Namespace) -> int:
    import signal
    import tempfile
    import threading

    from tvude.host.rig.firmware_rig import firmware_command
    from tvude.host.rig.sil_service import SilService, parse_serve_address
    from tvude.host.wire.link import DEFAULT_KEY, load_key

    parse_serve_address(args.mavlink)          # bad input before any build
    key = args.key or str(DEFAULT_KEY)
    load_key(key)
    robot = _robot(args)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with tempfile.TemporaryDirectory(prefix="tvude-sil-") as work:
        cmd = firmware_command(args.firmware) if args.firmware else \
            _sil_firmware(robot, args, work)
        rate = args.rate or _stability(args, robot).rate
        with SilService(robot, cmd, args.mavlink, key, rate=rate) as service:
            print(f"tvude sil: the rig's CAN bus is {service.can_address}", flush=True)
            print(f"tvude sil: serving MAVLink on {args.mavlink}", flush=True)
            while not stop.is_set() and service.running:
                stop.wait(0.2)
            service.check()
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="tvude", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    model = sub.add_parser("model", help="inspect a robot model")
    model_sub = model.add_subparsers(dest="model_command", required=True, parser_class=_Parser)
    info = model_sub.add_parser("info", help="joints, limits, masses, gravity torques, op counts")
    _add_robot_args(info, positional=True)
    info.add_argument("--payload", type=float, default=1.0, help="payload for the table, kg")
    info.set_defaults(func=cmd_model_info)
    gen = sub.add_parser("codegen", help="generate the C control core, its MicroPython module "
                         "and the portable MicroPython step")
    _add_new_folder(gen)
    gen.add_argument("--precision", choices=PRECISIONS, default=PRECISIONS[0])
    gen.add_argument("--coriolis", choices=CORIOLIS, default=CORIOLIS[0],
                     help="the torque law's C(q, q̇): Slotine–Li (default; Ṁ = C + Cᵀ, the "
                     "cheaper pass) or the Christoffel matrix")
    _add_model_command(gen, cmd_codegen)
    gains = sub.add_parser("gains", help="the velocity gains against the sampled loop's "
                           "stability bound")
    gains_sub = gains.add_subparsers(dest="gains_command", required=True, parser_class=_Parser)
    check = gains_sub.add_parser("check", help="the margin of every joint and gain; exits 1 "
                                 "when a gain is unsafe")
    derive = gains_sub.add_parser("derive", help="write safe gains for the rate and delay")
    derive.add_argument("--out", required=True, help="the TOML file to write")
    for p in (check, derive):
        _add_model_command(p, cmd_gains)
    fmu = sub.add_parser("fmu", help="build the plant (the true arm) as an FMI 2.0 "
                         "co-simulation FMU")
    fmu.add_argument("--out", required=True, help="the .fmu file to write")
    _add_robot_args(fmu)
    fmu.set_defaults(func=cmd_fmu)
    fw = sub.add_parser("firmware", help="the MicroPython firmware")
    fw_sub = fw.add_subparsers(dest="firmware_command", required=True, parser_class=_Parser)
    fwb = fw_sub.add_parser("build", help="build MicroPython with the core, its module and the "
                            "application frozen in (MICROPYTHON_DIR, or ../shared/micropython)")
    fwb.add_argument("--board", required=True, choices=("unix", "qemu", "teensy41"))
    _add_new_folder(fwb)
    _add_model_command(fwb, cmd_firmware_build)
    ex = sub.add_parser("experiment", help="the paper's experiments in co-simulation: "
                        "figures and metrics")
    ex.add_argument("scenario", choices=("free", "static", "transient", "all"))
    ex.add_argument("--controller", default=",".join(REPORT_ORDER),
                    help=f"comma-separated: {', '.join(CONTROLLERS)} (default: all three)")
    _add_stability_args(ex, rate_default=1000.0)
    ex.add_argument("--ude-gain", choices=("kappa_max", "kappa"), default="kappa_max",
                    help="UDE's constant gain: the best safe one, TvUDE's cap (default), or "
                    "TvUDE's κ_min as in the paper")
    ex.add_argument("--payload", type=float, default=1.0, help="unmodelled payload, kg")
    ex.add_argument("--release-at", type=float, default=0.8, help="transient: release time, s")
    ex.add_argument("--duration", type=float, default=None,
                    help="recorded time, s (default 4 s; transient 2.5 s)")
    ex.add_argument("--out", default="out/experiments", help="output folder")
    ex.add_argument("--json", default=None, help="also write the metrics JSON here")
    ex.add_argument("--via", choices=("cosim", "sil"), default="cosim",
                    help="cosim: the C core against the FMU directly (default); sil: the "
                    "firmware as its own process, CAN over loopback, emulated drives, the FMU")
    ex.add_argument("--firmware", default=None, help="--via sil: the firmware's command line "
                    "(the rig appends --rig ADDR --link PORT)")
    ex.add_argument("--bus-port", type=int, default=0, help="--via sil: the rig's CAN bus on "
                    "127.0.0.1:PORT, for `python -m can.logger -i tvude -c 127.0.0.1:PORT` "
                    "(default: any free port)")
    _add_robot_args(ex)
    ex.set_defaults(func=cmd_experiment)
    sw = sub.add_parser("sweep", help="Monte-Carlo or grid study of an experiment over plant "
                        "uncertainty and gains, on Dask")
    sw.add_argument("scenario", choices=("free", "static", "transient"))
    sw.add_argument("--samples", type=int, default=100, help="Monte-Carlo: samples (default 100)")
    sw.add_argument("--seed", type=int, default=0, help="the study's seed (default 0)")
    sw.add_argument("--plants", type=int, default=10, help="Monte-Carlo: plants every gain set "
                    "meets (samples = gain sets × plants; default 10)")
    sw.add_argument("--design", choices=("mc", "grid"), default="mc",
                    help="mc: Monte-Carlo (default); grid: every combination of --levels "
                    "values of the --vary factors")
    sw.add_argument("--vary", default=None, help="comma-separated factors to vary (default: "
                    "all; host/study/sweep.py FACTORS), the others nominal")
    sw.add_argument("--levels", type=int, default=3, help="grid: values per factor (default 3)")
    sw.add_argument("--controller", default=",".join(REPORT_ORDER),
                    help=f"comma-separated: {', '.join(CONTROLLERS)} (default: all three)")
    sw.add_argument("--duration", type=float, default=None,
                    help="recorded time, s (default 4 s; transient 2.5 s)")
    sw.add_argument("--scheduler", default=None, help="address of a running Dask scheduler "
                    "(default: a LocalCluster on this machine)")
    sw.add_argument("--workers", type=int, default=None,
                    help="LocalCluster: worker processes (default: one a core)")
    sw.add_argument("--serial", action="store_true",
                    help="run in this process, without Dask (the baseline of the speed-up)")
    sw.add_argument("--chunk", type=int, default=4, help="samples a task (default 4)")
    sw.add_argument("--out", default="out/sweep", help="output folder")
    sw.add_argument("--json", default=None, help="also write the summary JSON here")
    _add_robot_args(sw)
    sw.set_defaults(func=cmd_sweep)
    fl = sub.add_parser("faults", help="the fault matrix: faults × controllers through the rig, "
                        "each reaction checked (docs/faults.md); exits 1 if a cell is not as "
                        "expected")
    fl.add_argument("--controller", default=",".join(REPORT_ORDER),
                    help=f"comma-separated: {', '.join(CONTROLLERS)} (default: all three)")
    fl.add_argument("--fault", default=None, help="comma-separated fault names (default: all)")
    fl.add_argument("--via", choices=("sil",), default="sil", help="sil: the firmware in the rig")
    fl.add_argument("--firmware", default=None, help="the firmware's command line (default: "
                    "build the unix firmware into OUT/build/firmware)")
    fl.add_argument("--out", default="out/faults", help="output folder")
    fl.add_argument("--json", default=None, help="also write the matrix JSON here")
    _add_stability_args(fl, rate_default=1000.0)
    _add_robot_args(fl)
    fl.set_defaults(func=cmd_faults)
    run = sub.add_parser("run", help="run a task on the arm (or the rig): arm, stream, "
                         "supervise, log (docs/run.md)")
    run.add_argument("--sil", action="store_true", help="start the rig and run against it "
                     "(the default when no --link is given)")
    run.add_argument("--link", default=None, help="the firmware's MAVLink address: "
                     "udp:HOST:PORT or serial:/dev/ttyACM0[:BAUD]")
    run.add_argument("--can", default=None, help="watch the drives on this CAN bus: "
                     "INTERFACE:CHANNEL of python-can (socketcan:can0), or with --sil 'rig' "
                     "(the rig's bus)")
    run.add_argument("--task", default="line", help="line, joint:J=ANGLE,...[,duration=S], "
                     "or a TOML file of waypoints (docs/run.md)")
    run.add_argument("--controller", choices=tuple(REPORT_ORDER), default="tvude")
    run.add_argument("--key", default=None, help="the signing key file (default "
                     "~/.config/tvude/mavlink.key)")
    run.add_argument("--timeout", type=float, default=3.0, help="s to wait for the "
                     "firmware's HEARTBEAT before giving up (default 3)")
    run.add_argument("--out", default="out/run", help="output folder: run.tlog, "
                     "samples.parquet, run.png, metrics.json, transitions.json")
    run.add_argument("--json", default=None, help="also write the metrics JSON here")
    _add_robot_args(run)
    run.set_defaults(func=cmd_run)
    sil = sub.add_parser("sil", help="the rig as a service: firmware idle, drives and plant "
                         "at the control rate, MAVLink served until SIGINT/SIGTERM")
    sil.add_argument("--mavlink", required=True, help="udpin:127.0.0.1:PORT, where the "
                     "firmware's link socket serves MAVLink 2")
    sil.add_argument("--key", default=None, help="the signing key file (default "
                     "~/.config/tvude/mavlink.key; `tvude key new FILE` writes one)")
    sil.add_argument("--firmware", default=None, help="the firmware's command line (default: "
                     "built for the robot and rate, `tvude firmware build --board unix`)")
    _add_stability_args(sil)
    _add_robot_args(sil)
    sil.set_defaults(func=cmd_sil)
    key = sub.add_parser("key", help="the MAVLink signing key")
    key_sub = key.add_subparsers(dest="key_command", required=True, parser_class=_Parser)
    kn = key_sub.add_parser("new", help="write a new random key (64 hex characters, 0600)")
    kn.add_argument("file", help="the key file to write (must not exist)")
    kn.set_defaults(func=cmd_key_new)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except TvudeError as exc:
        print(f"tvude: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tvude: interrupted", file=sys.stderr)
        return 130

