"""``bauv-onboard``: the vehicle service (docs/protocol.md, Programs).

Exit status 0 after a clean stop (SIGINT/SIGTERM), 2 with a one-line reason on stderr for bad
arguments, a bad configuration file, hardware that cannot be opened or Zenoh endpoints that cannot
be used; never a traceback for a user's mistake.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import zenoh

from drivers.clock import SYSTEM_CLOCK
from onboard import compiled
from onboard.config import load
from onboard.hardware import Hardware, open_real
from onboard.host import LinuxHost, default_disk_path
from onboard.zenoh_io import ZenohIO
from protocol.cli import Parser, UsageError, run_main
from protocol.config import Config, ConfigError, ZenohConfig
from protocol.keys import check_id
from protocol.zconfig import add_zenoh_arguments, config_from_args, connect_endpoints, listen_endpoints

if TYPE_CHECKING:
    from onboard.fake_wiring import FakeWiring

PROG = "bauv-onboard"


def parser() -> argparse.ArgumentParser:
    p = Parser(
        prog=PROG, description="The BAUV vehicle service: control, failsafes and telemetry over Zenoh."
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        help="TOML configuration (default: docs/protocol.md, Default hardware inventory inventory)",
    )
    p.add_argument(
        "--fake", action="store_true", help="simulated bus and world instead of /dev/i2c-1 and the UART"
    )
    p.add_argument("--vehicle", metavar="ID", help="vehicle id, the key prefix bauv/<ID>/ (default bauv1)")
    # The defaults shown are the built-in ones; a --config file's [zenoh] table replaces them.
    add_zenoh_arguments(p, default_listen=ZenohConfig().listen, default_connect=ZenohConfig().connect)
    p.add_argument(
        "--record", metavar="DIR", help="record everything published and every command to MCAP files"
    )
    p.add_argument("--log-level", default="warning", choices=("debug", "info", "warning", "error"))
    return p


def _settings(args: argparse.Namespace) -> tuple[Config, str, zenoh.Config]:
    try:
        cfg = load(args.config)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    vehicle = args.vehicle if args.vehicle is not None else cfg.vehicle_id
    try:
        check_id(vehicle)
    except ValueError as exc:
        raise UsageError(f"--vehicle: {exc}") from None
    try:  # the TOML [zenoh] table is this program's default (protocol/zconfig.py has the rule)
        zconf = config_from_args(
            args,
            default_listen=cfg.zenoh.listen,
            default_connect=cfg.zenoh.connect,
            multicast=cfg.zenoh.multicast,
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    except zenoh.ZError as exc:
        raise UsageError(f"Zenoh configuration: {exc}") from None
    return cfg, vehicle, zconf


def main(argv: Sequence[str] | None = None) -> int:
    return run_main(PROG, lambda: _main(argv))


def _main(argv: Sequence[str] | None) -> int:
    args = parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format=f"{PROG}: %(levelname)s %(name)s: %(message)s")
    cfg, vehicle, zconf = _settings(args)
    return _run(args, cfg, vehicle, zconf)


@dataclass
class Opened:
    """Everything ``_run`` closes, in this order: hardware first (drives off), then Zenoh, then the
    recorder. ``wiring`` is the ``--fake`` simulation, which also owns the hardware's closing."""

    hw: Hardware
    io: ZenohIO
    recorder: Any
    wiring: FakeWiring | None

    def close(self) -> None:
        try:
            (self.wiring.close if self.wiring is not None else self.hw.close)()
        finally:
            try:
                self.io.close()
            finally:
                if self.recorder is not None:
                    self.recorder.close()


def _open_hardware(fake: bool, cfg: Config) -> tuple[Hardware, FakeWiring | None]:
    """The one seam between real and simulated hardware: the service gets a Hardware either way."""
    try:
        if fake:
            from onboard.fake_wiring import FakeWiring

            wiring = FakeWiring(cfg, clock=SYSTEM_CLOCK)
            return wiring.hardware, wiring
        return open_real(cfg, clock=SYSTEM_CLOCK), None
    except OSError as exc:
        hint = "" if fake else " (use --fake to run on the simulated bus)"
        raise UsageError(f"cannot open the hardware: {exc}{hint}") from None


def _open_all(args: argparse.Namespace, cfg: Config, vehicle: str, zconf: zenoh.Config) -> Opened:
    hw, wiring = _open_hardware(args.fake, cfg)
    close_hw = wiring.close if wiring is not None else hw.close
    recorder = None
    try:
        if args.record:
            recorder = _recorder(args.record, vehicle, cfg)
        io = ZenohIO(
            zconf, vehicle, on_publish=None if recorder is None else _recording_hook(recorder, vehicle)
        )
    except UsageError:
        close_hw()
        raise
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError and friends: port taken, bad endpoint
        close_hw()
        if recorder is not None:
            recorder.close()
        raise UsageError(f"cannot open the Zenoh session: {exc}") from None
    return Opened(hw, io, recorder, wiring)


def _recorder(directory: str, vehicle: str, cfg: Config) -> Any:
    from recording.recorder import Recorder

    mb = 1024 * 1024
    try:
        return Recorder(
            directory,
            vehicle,
            min_free_bytes=round(cfg.recording.min_free_mb * mb),
            max_file_bytes=round(cfg.recording.max_file_mb * mb),
            max_total_bytes=round(cfg.recording.max_total_mb * mb),
        )
    except (OSError, ValueError) as exc:
        raise UsageError(f"--record {directory}: {exc}") from None


def _recording_hook(recorder: Any, vehicle: str) -> Any:
    from protocol import keys

    def record(stream: str, payload: bytes, t_s: float) -> None:
        recorder.record(keys.under(vehicle, stream), payload, t_s)

    return record


def _run(args: argparse.Namespace, cfg: Config, vehicle: str, zconf: zenoh.Config) -> int:
    from onboard.service import Service

    opened = _open_all(args, cfg, vehicle, zconf)
    recorder = opened.recorder
    try:
        try:
            host = (
                opened.wiring.host if opened.wiring is not None else LinuxHost(default_disk_path(args.record))
            )
            gate = cfg.checklist.gate
            required = gate == "on" or (gate == "auto" and not args.fake)  # --fake: the demo arms freely
            service = Service(
                cfg,
                opened.hw,
                opened.io,
                recorder=recorder,
                host=host,
                checklist_required=required,
                config_path=args.config,
            )
        except ValueError as exc:  # e.g. a geometry whose neutral pose is outside the workspace
            raise UsageError(f"configuration: {exc}") from None
        if opened.wiring is not None:
            opened.wiring.serve_inject(opened.io, service.event)
        if recorder is not None:
            recorder.set_info(service.info())
            recorder.set_event_sink(service.event)  # disk-full deletions/pauses become vehicle events
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: service.stop())
        if args.zenoh_mode == "client":
            where = "a Zenoh client of " + (", ".join(connect_endpoints(zconf)) or "its config's router")
        else:
            where = "listening on " + (", ".join(listen_endpoints(zconf)) or "no endpoint")
        print(
            f"{PROG}: vehicle {vehicle} up{' (fake)' if args.fake else ''}, {where}; "
            + compiled.describe(compiled.compiled_modules()),
            file=sys.stderr,
            flush=True,
        )
        service.camera = _camera(cfg, opened, service, vehicle)
        try:
            service.run()
        finally:
            if service.camera is not None:
                service.camera.stop()
    finally:
        opened.close()
    return 0


def _camera(cfg: Config, opened: Opened, service: Any, vehicle: str) -> Any:
    """The nose camera's streamer, started; None without a camera (``camera.source = "none"``)."""
    from onboard.camera import CameraStreamer, FrameSource, real_source
    from protocol import keys

    source: FrameSource | None
    if cfg.camera.source == "synthetic":
        if opened.wiring is None:
            raise UsageError("camera.source = synthetic draws the simulated world: it needs --fake")
        source = opened.wiring.camera_source(cfg)
    else:
        source = real_source(cfg.camera)
    if source is None:
        return None
    recorder, record = opened.recorder, None
    if recorder is not None:
        key = keys.camera_jpeg(vehicle)

        def record(jpeg: bytes, header: dict[str, Any]) -> None:
            recorder.record_image(key, jpeg, float(header["t"]))

    return CameraStreamer(source, cfg.camera, opened.io.publish_camera, service.event, record=record).start()


if __name__ == "__main__":
    sys.exit(main())
