"""Command line: `rig simulate | replay | report | run | ctl | emulate | screenshot`."""

from __future__ import annotations

import argparse
import json
import math
import shlex
import signal
import sys
import time
from pathlib import Path

from . import __version__, characterize
from .calibration import cli as calibrate_cli
from .calibration.cli import add_calibration_option, calibration_for


class UsageError(Exception):
    """Bad input from the user: printed as one clear line, exit status 2."""


def _writable(*paths) -> None:
    """Refuse, before any work, an output whose folder does not exist."""
    for p in paths:
        if p is None:
            continue
        parent = Path(p).resolve().parent
        if not parent.is_dir():
            raise UsageError(f"{p}: folder {parent} does not exist")


def _positive(option: str, value, allow_zero: bool = False) -> None:
    """Refuse a duration, timeout or rate that is not a positive number."""
    if value is not None and not (value >= 0 if allow_zero else value > 0):
        raise UsageError(f"{option} must be {'>=' if allow_zero else '>'} 0, got {value:g}")


def _json_safe(x):
    """NaN and infinities are not JSON: write them as null."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x


def _dump_json(path, data) -> None:
    Path(path).write_text(json.dumps(_json_safe(data), indent=2) + "\n")


def _motion_and_rig(args):
    """The motion and the rig: --config wins, else the scenario's own rig, else the default."""
    from .config import ConfigError, load_rig
    from .emulator.config import default_rig
    from .emulator.motion import Trajectory, TrajectoryError
    from .emulator.scenarios import lookup

    implied = None
    if getattr(args, "trajectory", None):
        try:
            motion = Trajectory.from_csv(args.trajectory)
        except TrajectoryError as e:
            raise UsageError(str(e)) from e
    else:
        try:
            motion, implied = lookup(args.scenario)
        except ValueError as e:
            raise UsageError(str(e)) from e
    if getattr(args, "config", None):
        try:
            return motion, load_rig(args.config)
        except ConfigError as e:
            raise UsageError(str(e)) from e
    return motion, implied or default_rig()


def _check_viewer(args) -> None:
    """--viewer without a display: said before anything (an emulator, a link) is started."""
    from .viz import has_display

    if getattr(args, "viewer", False) and not has_display():
        raise UsageError("--viewer needs a display (DISPLAY or WAYLAND_DISPLAY); use --rrd FILE")


def _prepare_estimator() -> None:
    """Load the host's compiled kernels (rig.pipeline.warm_up); a machine's first run compiles
    them (10-30 s), and says so rather than sit silent."""
    import threading

    from .pipeline import warm_up

    t = time.monotonic()
    th = threading.Thread(target=warm_up, name="rig-warm-up", daemon=True)
    th.start()
    th.join(1.0)
    if th.is_alive():
        print("loading the host's compiled kernels (a machine's first run compiles them, ~30 s; cached after) ...",
              file=sys.stderr)  # fmt: skip
        th.join()
        print(f"kernels ready in {time.monotonic() - t:.0f} s", file=sys.stderr)


def _rerun_sink(args, default_rrd: str | None = None):
    from .viz import RerunSink

    if getattr(args, "connect", None):
        try:
            return RerunSink(connect=args.connect, memory_limit=args.memory_limit)
        except ValueError as e:
            raise UsageError(str(e)) from e
    if getattr(args, "viewer", False):
        _check_viewer(args)
        return RerunSink(spawn=True, memory_limit=args.memory_limit)
    rrd = getattr(args, "rrd", None) or default_rrd
    return RerunSink(save=rrd) if rrd else None


def _write_outputs(args, pipeline, session=None, **extra) -> dict:
    """The estimates CSV and the summary JSON; a live run's summary has the session's own
    account under "session" (link and port gaps, receive-queue overruns, CAN controller)."""
    from .pipeline import write_estimates_csv

    summary = pipeline.summary()
    if session is not None:
        summary["session"] = session.summary()
    summary.update(extra)
    if getattr(args, "estimates", None):
        write_estimates_csv(args.estimates, pipeline.estimates(), args.method)
    if getattr(args, "summary", None):
        _dump_json(args.summary, summary)
    return summary


def _print_link_summary(summary: dict, out=sys.stdout) -> None:
    from .protocol.messages import VERSION
    from .timesync import late_clock

    for node, version in summary.get("unknown_versions", {}).items():
        print(f"warning: node {node} speaks protocol version {version}, this host speaks {VERSION}: "
              "its frames were counted as unknown_version and dropped", file=sys.stderr)  # fmt: skip
    print(
        f"frames received {summary['frames_ok']}, rejected {summary['frames_rejected']}, "
        f"samples {summary['samples']}, samples lost {summary['samples_lost']}, "
        f"bytes skipped {summary['bytes_skipped']}",
        file=out,
    )
    for node, st in summary.get("nodes", {}).items():
        why = late_clock(st.get("clock", {}))
        if why:
            print(f"warning: node {node}: {why}: the link or this host did not keep up (or the link buffers "
                  "its frames); the discs' samples are aligned in time only that well", file=sys.stderr)  # fmt: skip


# ------------------------------------------------------------------ simulate


def cmd_simulate(args) -> int:
    from .emulator.simulate import simulate

    if args.duration <= 0:
        raise UsageError("--duration must be > 0")
    _writable(args.out, args.truth, args.raw_uart)
    motion, cfg = _motion_and_rig(args)
    if args.duration > (motion.duration or float("inf")) + 1e-9:
        print(f"note: the motion ends at {motion.duration} s; its last state is held", file=sys.stderr)
    meta = {"scenario": args.scenario, "trajectory": str(args.trajectory) if args.trajectory else None}
    if args.trajectory:  # the run's identity (run_id) covers the trajectory's content, not only its name
        import hashlib

        meta["trajectory_sha256"] = hashlib.sha256(Path(args.trajectory).read_bytes()).hexdigest()
    res = simulate(motion, cfg, args.duration, args.seed, capture=args.out, raw_uart=args.raw_uart, meta=meta)
    if args.truth:
        res.truth.write_csv(args.truth)
    print(f"{res.messages} messages, {res.wire_bytes} UART bytes, {len(res.truth.t)} samples"
          f" -> {args.out}" + (f", truth {args.truth}" if args.truth else "") + f" (run {res.run_id})")  # fmt: skip
    return 0


# ------------------------------------------------------------------ replay


def _progress(done: int, total: int, start: float) -> None:
    if not sys.stderr.isatty() or total <= 0:
        return
    frac = done / total
    bar = "#" * int(30 * frac)
    sys.stderr.write(f"\rreplay [{bar:<30}] {100 * frac:5.1f}%  {time.monotonic() - start:5.1f}s")
    if done >= total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _replay_can_log(pipeline, path: Path, start: float) -> int:
    """python-can's own log formats (candump .log, .asc, .blf, .csv, .trc, ...) through
    can.LogReader; frames with the same timestamp go in together."""
    import can

    from .transport.can_link import frame_flags

    if not path.is_file():
        raise UsageError(f"{path}: no such file")
    try:
        reader = can.LogReader(str(path))
    except (ValueError, OSError) as e:
        raise UsageError(f"{path}: not a log python-can reads: {e}") from e
    t_first = None
    batch: list = []
    batch_t = float("nan")
    try:
        for m in reader:
            if t_first is None:
                t_first = m.timestamp
            t = m.timestamp - t_first
            if batch and t != batch_t:
                pipeline.feed_can(batch, batch_t)
                batch = []
            batch.append((m.arbitration_id, frame_flags(m), bytes(m.data)))
            batch_t = t
    except Exception as e:  # a damaged log: keep what was read, say where it stopped
        if t_first is None:  # not one frame: not this format at all
            raise UsageError(f"{path}: not a {path.suffix or 'CAN'} log python-can can read ({e})") from e
        print(f"note: {path}: reading stopped: {e}", file=sys.stderr)
    if batch:
        pipeline.feed_can(batch, batch_t)
    return 0


def _live_view_of(records: list) -> tuple[list, dict]:
    """What the live run processed (without what its receive queue dropped: rig.host.live_view),
    and an account of the difference: overrun episodes, and the bytes and CAN frames dropped."""
    from .capture import Kind
    from .host import live_view

    kept = list(live_view(records))
    seen = {id(r) for r in kept}
    dropped = [r for r in records if id(r) not in seen]
    overruns = sum(1 for r in records if r.kind == Kind.EVENT and b'"rx_overrun"' in r.payload)
    return kept, {"overruns": overruns, "records": len(dropped),
                  "bytes": sum(len(r.payload) for r in dropped if r.kind == Kind.UART_RX),
                  "can_frames": sum(1 for r in dropped if r.kind == Kind.CAN_RX)}  # fmt: skip


def cmd_replay(args) -> int:
    from .capture import CaptureError, CaptureReader
    from .pipeline import Pipeline, replay_records

    if sum(bool(x) for x in (args.capture, args.raw_uart, args.can_log)) != 1:
        raise UsageError("replay takes exactly one of: a CAPTURE, --raw-uart FILE, --can-log FILE")
    if args.as_live and not args.capture:
        raise UsageError("--as-live needs a CAPTURE (only a capture records what the live run's queue dropped)")
    _writable(args.estimates, args.summary, args.rrd)
    pipeline = Pipeline(rerun=_rerun_sink(args), calibration=calibration_for(args))
    start = time.monotonic()
    damaged = ""
    not_live: dict = {}  # a capture's: what the live run did not process (its receive-queue overruns)
    try:
        if args.can_log:
            tail = _replay_can_log(pipeline, Path(args.can_log), start)
        elif args.raw_uart:
            path = Path(args.raw_uart)
            if not path.is_file():
                raise UsageError(f"{path}: no such file")
            total = path.stat().st_size
            with path.open("rb") as fh:
                done = 0
                while chunk := fh.read(1 << 16):
                    pipeline.feed_uart(chunk, float("nan"))
                    done += len(chunk)
                    _progress(done, total, start)
            tail = 0
        else:
            try:
                reader = CaptureReader(args.capture)
            except FileNotFoundError as e:
                raise UsageError(f"{args.capture}: no such file") from e
            except CaptureError as e:
                raise UsageError(str(e)) from e
            records = []
            try:
                records.extend(reader)
            except CaptureError as e:  # damaged in the middle: what came before it still counts
                damaged = f"{e}; replayed the {len(records)} records before it"
            live, not_live = _live_view_of(records)
            if args.as_live:
                records = live
            replay_records(pipeline, records, lambda i: _progress(i, len(records), start))
            tail = reader.truncated_tail
    finally:
        pipeline.finish()
    # A capture's replay says what it fed: everything, or only what the live run processed.
    extra = {"replay": {"as_live": args.as_live, "not_processed_live": not_live}} if args.capture else {}
    summary = _write_outputs(args, pipeline, **extra)
    _print_link_summary(summary)
    if args.capture and not_live["overruns"] and not args.as_live:
        what = f"{not_live['bytes']} bytes" if not_live["bytes"] else f"{not_live['can_frames']} CAN frames"
        print(f"note: the capture has {not_live['overruns']} receive-queue overrun(s): the live run did not "
              f"process {what} that this replay includes, so it replays more than the live run had; "
              "--as-live replays exactly what the live run processed", file=sys.stderr)  # fmt: skip
    if tail:
        print(f"note: the capture ends in a torn record ({tail} bytes ignored)", file=sys.stderr)
    if pipeline.unaligned_time:
        print("note: a raw UART dump has no receive times; nodes are aligned on their first sample",
              file=sys.stderr)  # fmt: skip
    if args.rrd:
        _print_rrd(args.rrd)
    if damaged:
        print(f"rig replay: error: {damaged}", file=sys.stderr)
        return 1
    return 0


# ------------------------------------------------------------------ run


def _host_link(args):
    """The link `rig run` reads: serial, python-can, or an emulated rig behind one of them."""
    from .transport.can_link import CanLink, CanLinkError
    from .transport.serial_link import MultiSerialLink, SerialLink, SerialLinkError

    try:
        if args.serial:
            ports = args.serial if isinstance(args.serial, list) else [args.serial]
            if len(ports) > 1:  # one port per disc
                return MultiSerialLink(ports, args.baud), f"serial {', '.join(ports)}"
            return SerialLink(ports[0], args.baud), f"serial {ports[0]}"
        interface, channel = args.interface, args.channel
        if args.can:
            interface, _, channel = args.can.partition(":")
            channel = channel or None
        extra = {}
        if interface == "slcan":
            extra["sleep_after_open"] = 0
        for item in args.can_arg:
            key, eq, value = item.partition("=")
            if not eq or not key:
                raise UsageError(f"--can-arg {item!r}: expected KEY=VALUE")
            extra[key] = int(value) if value.lstrip("-").isdigit() else value
        link = CanLink(interface, channel, bitrate=args.bitrate, fd=args.fd,
                       data_bitrate=args.data_bitrate, **extra)  # fmt: skip
        return link, f"CAN {link.name}"
    except (SerialLinkError, CanLinkError) as e:
        raise UsageError(str(e)) from e


def _link_from_config(args) -> None:
    """Fill the link flags the user did not give from the configuration's [link] table."""
    from .config import ConfigError, load_link

    try:
        link = load_link(args.config)
    except ConfigError as e:
        raise UsageError(str(e)) from e
    if args.serial or args.can or args.interface:
        return  # the command line names the link: it wins
    kind = link.get("kind", "serial" if "port" in link else "can")
    if kind == "serial":
        if "port" not in link:
            raise UsageError(f"{args.config}: [link] kind serial needs a port")
        args.serial = link["port"]
        args.baud = link.get("baud", args.baud)
        return
    args.interface = link.get("interface")
    args.channel = args.channel or link.get("channel")
    args.bitrate = args.bitrate or link.get("bitrate")
    args.fd = args.fd or link.get("fd", False)
    args.data_bitrate = args.data_bitrate or link.get("data_bitrate")
    args.can_arg = list(args.can_arg) + [f"{k}={v}" for k, v in link.get("can_args", {}).items()]


def cmd_run(args) -> int:
    from .capture import CaptureWriter
    from .host import Session
    from .pipeline import Pipeline

    _positive("--duration", args.duration)
    _writable(args.record, args.rrd, args.estimates, args.summary, args.truth_json)
    _check_viewer(args)
    connected = _rerun_sink(args) if args.connect else None  # a viewer that is not there: said first
    _prepare_estimator()  # before a rig or link starts: the stall would be a gap in the data
    emulated = None
    clock_t0 = time.monotonic()
    if args.emulate:
        from .emulator import links
        from .emulator.rig import EmulatedRig

        args.scenario, args.trajectory = args.emulate, None
        motion, cfg = _motion_and_rig(args)
        rig = EmulatedRig(cfg, motion, seed=args.seed, record_truth=True)
        try:
            emulated = links.start(args.link, rig, fd=args.fd or None, t0=clock_t0)
        except ValueError as e:
            raise UsageError(str(e)) from e
        how_long = f" for {args.duration:g} s" if args.duration else " until Ctrl-C"
        print(f"emulated rig ({args.emulate}) on {args.link}: {emulated.where}; running{how_long}", file=sys.stderr)
        link, where = emulated.open_host_link(), f"emulated {args.link}"
    elif args.serial or args.can or args.interface or args.channel or args.config:
        if args.config:
            _link_from_config(args)
        link, where = _host_link(args)
    else:
        raise UsageError("say where the rig is: --serial PORT, --can INTERFACE:CHANNEL, "
                         "--interface/--channel, or --emulate SCENARIO")  # fmt: skip
    default_rrd = None if (args.viewer or args.connect) else args.rrd
    sink = connected if connected is not None else _rerun_sink(args, default_rrd)
    pipeline = Pipeline(rerun=sink, calibration=calibration_for(args))
    capture = None
    if args.record:
        capture = CaptureWriter(args.record, {"rig": __version__, "source": "run", "link": link.kind,
                                              "where": where, "baud": args.baud})  # fmt: skip
    # A link that fails is reopened the way it was opened, until it is back.
    reopen = emulated.open_host_link if emulated is not None else (lambda: _host_link(args)[0])
    session = Session(link, pipeline, capture, t0=clock_t0, reopen=reopen)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    interrupted = False
    try:
        session.start_streaming()
        session.run(args.duration)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        session.close()  # the reader stops, what it queued is processed, the link closes
        if emulated is not None:
            emulated.close()
        if capture is not None:
            capture.close()
        pipeline.finish()
    summary = _write_outputs(args, pipeline, session)
    _print_link_summary(summary)
    for line in session.report():
        print(line, file=sys.stderr)
    if emulated is not None:
        if emulated.error is not None:
            raise emulated.error
        _print_truth_summary(pipeline, emulated.emulator.rig, args)
    if summary["frames_ok"] == 0 and not interrupted:
        print(f"rig run: error: nothing received from {where}: check the port or channel, its bit rate, "
              "and that the rig is powered and streaming", file=sys.stderr)  # fmt: skip
        return 1
    if args.rrd and sink is not None:
        _print_rrd(args.rrd)
    return 130 if interrupted else 0


def _print_rrd(path: str) -> None:
    """Where the recording is and how to open it (last, where the eye lands)."""
    print(f"rerun recording: {Path(path).resolve()}")
    print(f"open it with:    {shlex.quote(sys.executable)} -m rerun {shlex.quote(path)}")


def _print_truth_summary(pipeline, rig, args) -> None:
    import numpy as np

    from .evaluate import compare, format_table

    truth = rig.truth_table()
    est = pipeline.estimates()
    if len(truth.t) < 2 or len(est) == 0:
        print("no estimates: too little data", file=sys.stderr)
        return
    cmp = compare(est, truth)
    print(f"\nestimate error against the emulator's truth ({cmp['rows']} valid rows), m/s^2 and rad/s:")
    print(format_table(cmp))
    if not np.isfinite(est.w[est.valid]).any():
        print("gyro-free rate: none yet: it is referenced at the first still period (the body at rest "
              f"for {pipeline.estimator.rest_s:g} s), and this run had none", file=sys.stderr)  # fmt: skip
    if args.truth_json:
        _dump_json(args.truth_json, cmp)


# ------------------------------------------------------------------ report


def cmd_report(args) -> int:
    from .estimator.online import OnlineEstimator
    from .report import report

    for path in (args.capture, args.truth):
        if not Path(path).is_file():
            raise UsageError(f"{path}: no such file")
    _positive("--turns", args.turns)
    _positive("--out-rate", args.out_rate)
    _writable(args.json)
    try:
        est = OnlineEstimator(out_rate_hz=args.out_rate, turns=args.turns, model=args.model)
        rep, text = report(args.capture, args.truth, args.plots, est, calibration_for(args))
    except UnicodeDecodeError as e:
        raise UsageError(f"{args.truth}: not a truth CSV (binary data)") from e
    except ValueError as e:  # incl. a truth file of another run (rig.report.TruthMismatch)
        raise UsageError(str(e)) from e
    for warning in rep.get("warnings", []):
        print(f"rig report: warning: {warning}", file=sys.stderr)
    print(text)
    if args.json:
        _dump_json(args.json, rep)
    if args.plots:
        print(f"plots: {', '.join(rep['plots'])}")
    return 0


# ------------------------------------------------------------------ emulate


def cmd_emulate(args) -> int:
    from .emulator import links
    from .emulator.rig import EmulatedRig

    _positive("--duration", args.duration)
    motion, cfg = _motion_and_rig(args)
    rig = EmulatedRig(cfg, motion, seed=args.seed)
    try:
        emulated = links.start(args.link, rig, fd=args.fd)
    except ValueError as e:
        raise UsageError(str(e)) from e
    c = emulated.connect
    hint = {
        "pty": f"rig run --serial {emulated.where}",
        "ptys": "rig run " + " ".join(f"--serial {p}" for p in c.get("ports", [])),
        "slcan": f"rig run --interface slcan --channel {c.get('channel')} --bitrate 1000000"
        + (" --fd --data-bitrate 5000000" if c.get("fd") else ""),
        "socketcand": f"rig run --can socketcand:can0 --can-arg host=127.0.0.1 --can-arg port={c.get('port')}",
    }[args.link]
    print(f"emulated rig ({args.scenario or args.trajectory}) on {args.link}: {emulated.where}", flush=True)
    print(f"connect with: {hint}", flush=True)
    try:
        end = time.monotonic() + args.duration if args.duration else None
        while end is None or time.monotonic() < end:
            time.sleep(0.2)
            if emulated.error is not None:
                raise emulated.error
    except KeyboardInterrupt:
        pass
    finally:
        emulated.close()
    return 0


CTL_COMMANDS = {
    "start": ("START", None), "stop": ("STOP", None), "info": ("GET_INFO", None),
    "status": ("GET_STATUS", None), "reset-counters": ("RESET_COUNTERS", None),
    "set-odr": ("SET_ODR", "Hz"), "set-range": ("SET_RANGE", "g"), "set-speed": ("SET_SPEED", "rad/s"),
    "set-cal": ("SET_CALIBRATION", None),
}  # fmt: skip
CAL_OPTIONS = ("radius_m", "mount_angle_rad", "tilt_rad", "filter_delay_s", "encoder_latency_s", "scale")


def _ctl_calibration(args):
    """set-cal's six values (SPEC 5.5.1), every one required; None for the other actions."""
    from .protocol.messages import Calibration

    given = {k: getattr(args, k) for k in CAL_OPTIONS if getattr(args, k) is not None}
    if args.action != "set-cal":
        if given:
            raise UsageError(f"--{next(iter(given)).replace('_', '-')} is for set-cal only")
        return None
    missing = [f"--{k.replace('_', '-')}" for k in CAL_OPTIONS if k not in given]
    if missing:
        raise UsageError(f"set-cal needs {', '.join(missing)}")
    if args.node is None:  # the constants are one disc's: never broadcast them by default
        raise UsageError("set-cal needs --node N (each disc has its own calibration)")
    return Calibration(**given)


def cmd_ctl(args) -> int:
    import struct

    from .emulator.motion import G
    from .host import CommandNack, CommandTimeout, Session
    from .pipeline import Pipeline
    from .protocol.messages import BROADCAST_NODE, Command, Opcode

    op_name, unit = CTL_COMMANDS[args.action]
    _positive("--timeout", args.timeout)
    _positive("--discover", args.discover, allow_zero=True)
    if unit is None and args.value is not None:
        raise UsageError(f"{args.action} takes no value")
    cal = _ctl_calibration(args)
    if cal is not None:
        cmd_args = cal.pack()
    elif unit is not None:
        if args.value is None:
            raise UsageError(f"{args.action} needs a value in {unit}")
        value = args.value * G if unit == "g" else args.value
        cmd_args = struct.pack("<f", value)
    else:
        cmd_args = b""
    if args.node is not None and not 1 <= args.node <= 127:
        raise UsageError(f"--node {args.node}: node ids are 1..127 (leave it out for every node)")
    link, where = _host_link(args)
    pipeline = Pipeline()
    session = Session(link, pipeline, status_line=False, timesync=False)
    node = args.node if args.node is not None else BROADCAST_NODE
    try:
        if node == BROADCAST_NODE:  # learn who is there first: every node sends STATUS within 1 s
            end = session.now() + args.discover
            while session.now() < end:
                session.poll()
        acks = session.command(Command(node, Opcode[op_name], cmd_args), timeout=args.timeout)
        want = {"GET_INFO": "info", "GET_STATUS": "status", "SET_CALIBRATION": "info"}.get(op_name)
        if want:  # the ACK comes first, then the answer itself
            end = session.now() + args.timeout
            seen = {a.node: getattr(pipeline.tracker.nodes[a.node], want) for a in acks}
            while session.now() < end and any(getattr(pipeline.tracker.nodes[n], want) is seen[n] for n in seen):
                session.poll()
    except CommandTimeout as e:
        print(f"rig ctl: {e} ({where})", file=sys.stderr)
        return 4
    except CommandNack as e:
        why = cal.problem() if cal is not None else None  # the node gives a code; name the field too
        print(f"rig ctl: NACK: {e}" + (f" ({why})" if why else ""), file=sys.stderr)
        return 3
    finally:
        link.close()
    for a in acks:
        line = {"node": a.node, "command": args.action, "result": "ok"}
        st = pipeline.tracker.nodes[a.node]
        if op_name in ("GET_INFO", "SET_CALIBRATION") and st.info is not None:
            line["info"] = {k: getattr(st.info, k) for k in st.info.__dataclass_fields__ if not k.startswith("_")}
        if op_name == "GET_STATUS" and st.status is not None:
            line["status"] = {k: getattr(st.status, k) for k in st.status.__dataclass_fields__ if not k.startswith("_")}
        print(json.dumps(line, default=str))
    return 0


def cmd_screenshot(args) -> int:
    import re

    from .screenshot import screenshot

    if not re.fullmatch(r"[1-9][0-9]*x[1-9][0-9]*", args.size):
        raise UsageError(f"--size {args.size}: expected WIDTHxHEIGHT in points, e.g. 1600x1000")
    _writable(args.out)
    try:
        with open(args.rrd, "rb") as fh:
            if fh.read(3) != b"RRF":
                raise UsageError(f"{args.rrd}: not a rerun recording (.rrd)")
    except FileNotFoundError as e:
        raise UsageError(f"{args.rrd}: no such file") from e
    try:
        out = screenshot(args.rrd, args.out, args.size)
    except (FileNotFoundError, RuntimeError) as e:
        raise UsageError(str(e)) from e
    print(out)
    return 0


# ------------------------------------------------------------------ parser


def _add_motion(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--scenario", help="built-in motion: " + ", ".join(sorted(_scenario_names())))
    g.add_argument("--trajectory", type=Path, help="trajectory CSV: t,fx,fy,fz,wx,wy,wz")
    p.add_argument("--config", type=Path, help="rig configuration TOML (examples/*.toml)")


def _scenario_names():
    from .emulator.scenarios import SCENARIOS

    return SCENARIOS


def _add_can(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("CAN (python-can; left out, python-can's own config file and environment apply)")
    g.add_argument("--interface", help="python-can interface: socketcan, slcan, pcan, kvaser, socketcand, ...")
    g.add_argument("--channel", help="python-can channel: can0, /dev/ttyACM0, PCAN_USBBUS1, ...")
    g.add_argument("--bitrate", type=int, help="nominal bit rate, bit/s")
    g.add_argument("--fd", action="store_true", help="CAN FD")
    g.add_argument("--data-bitrate", type=int, help="CAN FD data-phase bit rate, bit/s")
    g.add_argument(
        "--can-arg",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other can.Bus keyword, e.g. host=127.0.0.1 port=29536 (socketcand); repeatable",
    )


def _add_rerun(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rrd", help="save the rerun recording to this .rrd file")
    p.add_argument("--viewer", action="store_true", help="spawn the rerun viewer (needs a display)")
    p.add_argument("--connect", metavar="URL", help="send to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    p.add_argument("--memory-limit", default="1GiB", help="viewer memory limit (default 1GiB)")


def _add_outputs(p: argparse.ArgumentParser) -> None:
    p.add_argument("--estimates", help="write estimates CSV (t,fx,fy,fz,wx,wy,wz,valid,...)")
    p.add_argument(
        "--method",
        choices=("ls", "four-point"),
        default="ls",
        help="estimate in the first columns of --estimates (default ls)",
    )
    p.add_argument("--summary", help="write the run's summary JSON (decoder, nodes; rig run: the session's link too)")


def build_parser() -> argparse.ArgumentParser:
    from .emulator.links import LINKS as EMULATED_LINKS

    p = argparse.ArgumentParser(prog="rig", description="Bench software for a gyro-free IMU made of three "
                                "spinning discs: simulate, replay, report, run, ctl, emulate, screenshot, "
                                "calibrate, characterize.")  # fmt: skip
    p.add_argument("--version", action="version", version=f"rig {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="run the emulated rig offline into a capture and a truth file")
    _add_motion(s)
    s.add_argument("--duration", type=float, required=True, help="seconds of emulated time")
    s.add_argument("--seed", type=int, default=0, help="emulator seed: the same seed, the same run (default 0)")
    s.add_argument("--out", required=True, help="capture file to write")
    s.add_argument("--truth", help="truth CSV to write")
    s.add_argument("--raw-uart", help="also write the exact UART byte stream")
    s.set_defaults(func=cmd_simulate)

    r = sub.add_parser("replay", help="decode and estimate from a capture or a raw UART dump")
    r.add_argument("capture", nargs="?", help="capture file (from rig simulate or rig run --record)")
    r.add_argument("--raw-uart", help="a raw UART byte dump instead of a capture")
    r.add_argument("--can-log", help="a python-can log (candump .log, .asc, .blf, ...) instead of a capture")
    _add_outputs(r)
    r.add_argument("--rrd", help="save the rerun recording to this .rrd file")
    r.add_argument(
        "--as-live",
        action="store_true",
        help="replay only what the live run processed: leave out what its receive queue dropped "
        "in an overrun (the capture keeps it); the estimates then equal the live run's",
    )
    add_calibration_option(r)
    r.set_defaults(func=cmd_replay, viewer=False, connect=None, memory_limit="1GiB")

    u = sub.add_parser("run", help="connect to a rig (real or emulated) and stream it live")
    g = u.add_mutually_exclusive_group()
    g.add_argument(
        "--serial", metavar="PORT", action="append", help="serial port or pyserial URL; repeat it for one port per disc"
    )
    g.add_argument("--can", metavar="INTERFACE:CHANNEL", help="python-can interface and channel, e.g. socketcan:can0")
    g.add_argument("--emulate", metavar="SCENARIO", help="run the emulated rig behind --link")
    u.add_argument("--baud", type=int, default=3_000_000, help="serial bit rate (default 3000000)")
    _add_can(u)
    u.add_argument(
        "--link",
        choices=EMULATED_LINKS,
        default="pty",
        help="with --emulate: the link the emulated rig sits behind: pty (one shared UART), ptys "
        "(one UART per disc), virtual, slcan, socketcand (default pty)",
    )
    u.add_argument("--duration", type=float, help="stop after this many seconds (default: Ctrl-C)")
    u.add_argument("--record", help="capture every received byte to this file")
    u.add_argument("--seed", type=int, default=0, help="emulator seed (with --emulate)")
    u.add_argument("--truth-json", help="with --emulate: write the error against truth as JSON")
    u.add_argument(
        "--config",
        type=Path,
        help="rig configuration TOML: its [link] says where the rig is; with --emulate, the emulated rig",
    )
    _add_rerun(u)
    _add_outputs(u)
    add_calibration_option(u)
    u.set_defaults(func=cmd_run)

    rp = sub.add_parser("report", help="a capture against its truth: error table, Cramér–Rao bound, plots")
    rp.add_argument("capture", help="capture file (from rig simulate)")
    rp.add_argument("--truth", required=True, help="truth CSV (from rig simulate --truth)")
    rp.add_argument("--plots", help="directory for the PNG plots")
    rp.add_argument("--json", help="write the report as JSON")
    rp.add_argument("--turns", type=float, default=3.0, help="least-squares window, revolutions (default 3)")
    rp.add_argument(
        "--model",
        default="quadratic",
        choices=("const", "trend", "linear", "quad", "full", "quadratic"),
        help="least-squares model (default quadratic; rig/estimator/demod.py)",
    )
    rp.add_argument("--out-rate", type=float, default=200.0, help="output rate, Hz (default 200)")
    add_calibration_option(rp)
    rp.set_defaults(func=cmd_report)

    e = sub.add_parser("emulate", help="run the emulated prototype alone and print where to connect")
    e.add_argument(
        "--link",
        choices=[link for link in EMULATED_LINKS if link != "virtual"],  # (python-can's virtual bus: one process)
        default="pty",
        help="pty: one shared UART; ptys: one UART per disc; slcan: an SLCAN adapter on a pty; "
        "socketcand: a server on 127.0.0.1 (default pty). A virtual CAN bus lives inside one process: "
        "`rig run --emulate SCENARIO --link virtual`",
    )
    e.add_argument(
        "--fd",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="slcan: a CAN FD adapter (the default) or, with --no-fd, a CAN 2.0 one",
    )
    e.add_argument("--scenario", default="static", help="built-in motion (default static): see rig simulate --help")
    e.add_argument("--trajectory", type=Path, help="trajectory CSV: t,fx,fy,fz,wx,wy,wz")
    e.add_argument("--config", type=Path, help="rig configuration TOML (examples/*.toml)")
    e.add_argument("--seed", type=int, default=0, help="emulator seed (default 0)")
    e.add_argument("--duration", type=float, help="stop after this many seconds (default: Ctrl-C)")
    e.set_defaults(func=cmd_emulate)
    c = sub.add_parser("ctl", help="send one command to the nodes and wait for the ACK",
                       description="Exit status: 0 acknowledged, 3 refused (NACK, with the reason), "
                       "4 no ACK within --timeout, 2 bad arguments or link.")  # fmt: skip
    c.add_argument("action", choices=sorted(CTL_COMMANDS))
    c.add_argument("value", type=float, nargs="?", help="set-odr: Hz; set-range: g; set-speed: rad/s")
    cg = c.add_mutually_exclusive_group()
    cg.add_argument("--serial", metavar="PORT", help="serial port or pyserial URL")
    cg.add_argument("--can", metavar="INTERFACE:CHANNEL", help="python-can interface and channel")
    c.add_argument("--baud", type=int, default=3_000_000, help="serial bit rate (default 3000000)")
    _add_can(c)
    c.add_argument("--node", type=int, help="node id (default: every node)")
    c.add_argument("--timeout", type=float, default=0.5, help="seconds to wait for each ACK (default 0.5)")
    c.add_argument(
        "--discover", type=float, default=1.2, help="with every node: seconds to listen for nodes first (default 1.2)"
    )
    for k in CAL_OPTIONS:  # set-cal: the six calibrated DEVICE_INFO constants (protocol/SPEC.md 5.5.1)
        unit = {"m": "m", "rad": "rad", "s": "s"}.get(k.rsplit("_", 1)[-1], "m/s² per LSB")
        c.add_argument(f"--{k.replace('_', '-')}", dest=k, type=float, help=f"set-cal: {k}, {unit}")
    c.set_defaults(func=cmd_ctl)

    sh = sub.add_parser("screenshot", help="a PNG of a .rrd recording, from the real viewer run headless")
    sh.add_argument("rrd", help="rerun recording (.rrd)")
    sh.add_argument("--out", required=True, help="PNG to write")
    sh.add_argument("--size", default="1600x1000", help="window size in points (default 1600x1000)")
    sh.set_defaults(func=cmd_screenshot)
    calibrate_cli.add_parser(sub)  # rig calibrate (rig/calibration/cli.py)
    characterize.add_parser(sub)  # rig characterize (rig/characterize.py)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as e:
        print(f"rig {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
