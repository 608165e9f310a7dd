"""`rig calibrate`: bench calibration from captures of the procedures, or on the emulated rig.

    rig calibrate --static STATIC.rigcap --sweep SWEEP.rigcap -o cal.toml [--g 9.80665]
    rig calibrate --emulate [--config RIG.toml] [--seed N] [--dir DIR] -o cal.toml
    rig calibrate --record-sweep SWEEP.rigcap (--serial PORT | --can I:C ...)   # live: SET_SPEED steps
    ... [--send (--serial PORT | --can I:C ...)]   # and SET_CALIBRATION to every node calibrated

Exit status 0, 2 on bad input (a missing file, a capture without a sweep, ...),
3 when a node refuses the calibration, 4 when it does not answer.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

G_STANDARD = 9.80665  # as rig.emulator.motion.G (not imported: the parser must load light)
SHOWN = {"radius_m": (1e3, "mm"), "mount_angle_rad": (57.29577951308232, "deg"), "tilt_rad": (57.29577951308232, "deg"),
         "delay_s": (1e3, "ms"), "scale_factor": (1.0, ""), "bias": (1.0, "m/s^2")}  # fmt: skip


def add_parser(subparsers) -> argparse.ArgumentParser:
    from ..cli import _add_can

    p = subparsers.add_parser(
        "calibrate", help="bench calibration: radius, phase (mount and delay), tilt, scale, bias per disc",
        description="Fit the static positions (each body axis up, then down, a few seconds each) and a disc "
        "speed sweep (one orientation, gravity in every disc's plane) into a calibration file the estimator "
        "uses (rig replay/run/report --calibration FILE). Exit status: 0 done, 2 bad input, 3 a node refused "
        "--send, 4 no ACK.")  # fmt: skip
    p.add_argument("--static", type=Path, help="capture of the static positions (rig run --record, turning the rig)")
    p.add_argument("--sweep", type=Path, help="capture of the speed sweep (rig calibrate --record-sweep)")
    p.add_argument("--emulate", action="store_true", help="record both procedures on the emulated rig, then fit")
    p.add_argument("--config", type=Path, help="with --emulate: the rig TOML (its [disc.reported] is what the nodes "
                   "report); default: the default emulated rig")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="with --emulate: emulator seed (default 0)")
    p.add_argument("--dir", type=Path, help="with --emulate: keep the two captures here (default: a temporary folder)")
    p.add_argument(
        "--record-sweep",
        type=Path,
        metavar="CAPTURE",
        help="live: step every disc's speed (SET_SPEED) and record the sweep into CAPTURE",
    )
    p.add_argument("-o", "--out", type=Path, help="calibration file to write (TOML)")
    p.add_argument("--g", type=float, default=G_STANDARD, help=f"local gravity, m/s^2 (default {G_STANDARD})")
    p.add_argument("--min-hold", type=float, default=1.0, help="shortest still hold that counts, s (default 1)")
    p.add_argument(
        "--send",
        action="store_true",
        help="send the result to the nodes (SET_CALIBRATION) over --serial/--can, then check DEVICE_INFO",
    )
    p.add_argument("--serial", metavar="PORT", help="serial port of the rig (--send, --record-sweep)")
    p.add_argument(
        "--can", metavar="INTERFACE:CHANNEL", help="python-can interface and channel (--send, --record-sweep)"
    )
    p.add_argument("--baud", type=int, default=3_000_000, help="serial bit rate (default 3000000)")
    _add_can(p)
    p.set_defaults(func=run)
    return p


def _fail(msg: str) -> int:
    print(f"rig calibrate: error: {msg}", file=sys.stderr)
    return 2


def run(args) -> int:
    from ..cli import UsageError, _writable
    from .calfile import CalibrationFileError
    from .extract import CalibrationError

    try:
        _writable(args.out, args.record_sweep)
        if args.record_sweep:
            return _record_sweep(args)
        if args.emulate:
            if args.static or args.sweep:
                return _fail("--emulate records its own captures: leave out --static and --sweep")
            cal = _emulate(args)
        else:
            if not (args.static and args.sweep):
                return _fail("needs --static CAPTURE and --sweep CAPTURE (or --emulate, or --record-sweep)")
            from .calibrate import calibrate

            cal = calibrate(args.static, args.sweep, args.g, args.min_hold)
    except (CalibrationError, CalibrationFileError, UsageError) as e:
        return _fail(str(e))
    print(summary(cal))
    if args.out:
        cal.write(args.out)
        print(f"calibration -> {args.out}")
    elif not args.send:
        print("note: no -o FILE given: nothing written", file=sys.stderr)
    if args.send:
        return _send(args, cal)
    return 0


def summary(cal) -> str:
    from .procedures import PARAMS

    lines = [f"{'node':<6}{'axis':<5}" + "".join(f"{k + (' ' + u if u else ''):>24}" for k, (_, u) in SHOWN.items())]
    for n in sorted(cal.nodes.values(), key=lambda n: n.node):
        cells = "".join(f"{n.value[k] * s:>13.5g} ±{n.sigma[k] * s:<9.2g}" for k, (s, _) in SHOWN.items())
        lines.append(f"{n.node:<6}{n.axis:<5}{cells}")
    assert set(SHOWN) == set(PARAMS)
    return "\n".join(lines)


def _emulate(args):
    from ..config import ConfigError, load_rig
    from ..emulator.config import default_rig
    from .bench import emulate_procedures
    from .calibrate import calibrate
    from .extract import CalibrationError

    try:
        cfg = load_rig(args.config) if args.config else default_rig()
    except ConfigError as e:
        raise CalibrationError(str(e)) from e
    if args.dir is not None:
        args.dir.mkdir(parents=True, exist_ok=True)
        static, sweep, _ = emulate_procedures(args.dir, cfg, args.seed)
        print(f"recorded {static} and {sweep}", file=sys.stderr)
        return calibrate(static, sweep, args.g, args.min_hold)
    with tempfile.TemporaryDirectory() as tmp:
        static, sweep, _ = emulate_procedures(tmp, cfg, args.seed)
        return calibrate(static, sweep, args.g, args.min_hold)


def _link(args):
    from ..cli import UsageError, _host_link

    if not (args.serial or args.can or args.interface):
        raise UsageError("say where the rig is: --serial PORT or --can INTERFACE:CHANNEL")
    return _host_link(args)


def _send(args, cal) -> int:
    """SET_CALIBRATION to every calibrated node; each answers ACK then DEVICE_INFO with the values."""
    from ..cli import UsageError
    from ..host import CommandNack, CommandTimeout, Session
    from ..pipeline import Pipeline
    from ..protocol.messages import Calibration, Command, Opcode
    from .calfile import CalibrationFile

    try:
        link, where = _link(args)
    except UsageError as e:
        return _fail(str(e))
    pipeline = Pipeline()
    session = Session(link, pipeline, status_line=False, timesync=False)
    try:
        end = session.now() + 1.5  # every node sends STATUS within a second: learn who is there
        while session.now() < end:
            session.poll()
        for n in sorted(cal.nodes.values(), key=lambda n: n.node):
            st = pipeline.tracker.nodes.get(n.node)
            if st is None or st.info is None:
                return _fail(f"node {n.node} is not on {where}")
            if st.info.serial != n.serial:
                return _fail(f"node {n.node} on {where} is serial {st.info.serial:#x}, calibrated {n.serial:#x}")
            info, _ = CalibrationFile({n.node: n}, {}).apply(st.info)
            c = Calibration.of(info)
            why = c.problem()
            if why:
                return _fail(f"node {n.node}: {why}: not sent")
            session.command(Command(n.node, Opcode.SET_CALIBRATION, c.pack()))
            print(f"node {n.node}: SET_CALIBRATION acknowledged")
    except CommandTimeout as e:
        print(f"rig calibrate: {e} ({where})", file=sys.stderr)
        return 4
    except CommandNack as e:
        print(f"rig calibrate: NACK: {e}", file=sys.stderr)
        return 3
    finally:
        link.close()
    return 0


def _record_sweep(args) -> int:
    from .. import __version__
    from ..capture import CaptureWriter
    from ..cli import UsageError
    from ..host import CommandError, Session
    from ..pipeline import Pipeline
    from .bench import record_live_sweep

    try:
        link, where = _link(args)
    except UsageError as e:
        return _fail(str(e))
    pipeline = Pipeline()
    with CaptureWriter(args.record_sweep, {"rig": __version__, "source": "calibrate --record-sweep",
                                           "link": link.kind, "where": where, "baud": args.baud}) as cap:  # fmt: skip
        session = Session(link, pipeline, cap)
        try:
            session.start_streaming()
            end = session.now() + 1.5
            while session.now() < end:
                session.poll()
            rates = {n: st.status.disc_rate for n, st in pipeline.tracker.nodes.items() if st.status is not None}
            if len(rates) < 3:
                return _fail(f"{len(rates)} nodes answered on {where}; the sweep needs all three discs")
            print(f"sweeping {', '.join(f'node {n} from {w:.0f} rad/s' for n, w in sorted(rates.items()))}; keep "
                  "the rig still", file=sys.stderr)  # fmt: skip
            record_live_sweep(session, str(args.record_sweep), rates)
        except CommandError as e:
            return _fail(f"{where}: {e}")
        finally:
            link.close()
    print(f"speed sweep -> {args.record_sweep}")
    return 0


# ------------------------------------------------------------------ --calibration for replay, run, report


def add_calibration_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--calibration",
        type=Path,
        metavar="FILE",
        help="calibration file (rig calibrate): its constants replace the nodes' DEVICE_INFO ones",
    )


def calibration_for(args):
    """The CalibrationFile `--calibration` names, else the one the rig TOML's [rig] names, else None.
    Raises the CLI's UsageError on a missing or malformed file."""
    import tomllib

    from ..cli import UsageError
    from .calfile import CalibrationFileError, read

    path = getattr(args, "calibration", None)
    config = getattr(args, "config", None)
    if path is None and config is not None:
        try:
            rig = tomllib.loads(Path(config).read_text()).get("rig", {})
        except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
            rig = {}  # the config's own reader reports what is wrong with it
        if isinstance(rig, dict) and isinstance(rig.get("calibration"), str):
            path = Path(config).parent / rig["calibration"]
    if path is None:
        return None
    try:
        return read(path)
    except CalibrationFileError as e:
        raise UsageError(str(e)) from e


def warn_mismatched(cal) -> None:
    for node, why in sorted(getattr(cal, "mismatched", {}).items()):
        print(f"warning: calibration not applied to node {node}: {why}", file=sys.stderr)
