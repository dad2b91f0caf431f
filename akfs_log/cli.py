"""The ``akfs-log`` command line: parse options, build specs, call :mod:`akfs_log.app`, render.
The only place that prints and sets exit codes (0 done, 1 processing failure, 2 bad usage or
input). Options come from spec fields; a `field` in a library message is shown as its flag.

May import everything below it (docs/ARCHITECTURE.md); the only module that imports click and rich,
prints or exits.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from . import __version__, errors
from . import signals as plumbing
from .app import specs as sp
from .app.stderr import without_native_noise
from .errors import AkfsError, check_signals, received_signal
from .render import Bar, line, log_line, say, table, user_text
from .scratch import remove_stale_runs

TYPES = {"str": str, "float": float, "int": int, "Path": click.Path(path_type=Path)}
Fn = Callable[..., Any]


def _floats(ctx: click.Context, param: click.Parameter, value: str | None) -> tuple | None:
    try:
        return None if value is None else tuple(float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter("expected comma-separated numbers") from None


def _option(f: dataclasses.Field) -> Fn:
    """The click option of a spec field: flag, type, default and help from the field."""
    meta, name = f.metadata, f.name.replace("_", "-")
    flag = meta.get("flag", f"--{name}")
    kw: dict[str, Any] = {"help": meta["help"], "default": f.default, "show_default": True}
    if "choices" in meta:
        kw["type"] = click.Choice(meta["choices"])
    elif f.type in ("bool", "bool | None"):  # --x (default off) or --x/--no-x
        kw.update(is_flag=True, show_default=f.default is True)
        flag = flag if f.default is False else f"{flag}/--no-{name}"
    elif f.type.startswith("tuple"):
        kw.update(callback=_floats, metavar="A,B,...")
    else:
        kw["type"] = TYPES[str(f.type).split(" ")[0]]
    kw.update({k: meta[k] for k in ("required", "metavar", "flag_value") if k in meta})
    return click.option(flag, f.name, **kw)


def options(*specs: type, skip: tuple[str, ...] = ()) -> Callable[[Fn], Fn]:
    """Decorates a command with the options of the spec classes' fields."""

    def decorate(command: Fn) -> Fn:
        for cls in reversed(specs):
            for f in reversed(dataclasses.fields(cls)):
                command = command if f.name in {*skip, "path"} else _option(f)(command)
        return command

    return decorate


def spec(cls: type, kwargs: dict, **extra: Any) -> Any:
    """Pops ``cls``'s fields out of a command's kwargs and builds it."""
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: kwargs.pop(k) for k in list(kwargs) if k in names}, **extra)


def strategy(kwargs: dict) -> sp.StrategySpec:
    return spec(sp.StrategyOptions, kwargs).spec(spec(sp.SelectorConfig, kwargs))


def failure(exc: BaseException) -> tuple[str, int]:
    """The one line and the exit code of what ended a command (:func:`.errors.described`), each
    `field` in it shown as this command's flag."""
    text, code = errors.described(exc, "; AKFS_DEBUG=1 shows where")
    text = " ".join(text.split())  # one line, whatever a library's message spans (YAML's do)
    return (user_text(text) if isinstance(exc, AkfsError) else text), code


class Command(click.Command):
    """A command whose end, whatever it is, is one red line and an exit code, no traceback."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            plumbing.unwinding_signals()
            remove_stale_runs()  # a killed run's scratch folder, whatever command it ran
            with without_native_noise():  # no libpng lines beside ours
                result = super().invoke(ctx)
            check_signals()  # a signal whose exception something swallowed: not a success
            sys.stdout.flush()  # (a closed pipe shows here, not at exit)
            return result
        except (SystemExit, click.exceptions.Exit, click.ClickException):
            raise
        except BrokenPipeError:  # the reader of our stdout has gone (| head): quietly, as Unix
            plumbing.stdout_closed()
            ctx.exit(plumbing.CLOSED_PIPE_EXIT)
        except BaseException as exc:
            plumbing.defer_signals()  # the command is ending: a second Ctrl-C (timeout forwards
            # the group's SIGINT again) cannot cut its one line short with a traceback
            if os.environ.get("AKFS_DEBUG") and not isinstance(exc, AkfsError):
                raise
            # after a signal, its own end whatever its exception turned into (numba interrupted
            # mid-compile raises "no compiled object yet" instead)
            text, code = failure(received_signal() or exc)
            line("error: ", "bold red", text)  # one line, never wrapped; text, not markup
            ctx.exit(code)
        finally:
            plumbing.command_ended()


quiet = click.option("--quiet", is_flag=True, help="No progress bar.")
force = click.option("--force", is_flag=True, help="Replace the output if it exists.")
SELECTING = (sp.SelectorConfig, sp.SourceOptions, sp.StrategyOptions)  # every command that selects
input_arg = click.argument("input_path", metavar="INPUT", type=click.Path(path_type=Path))
out_arg = click.argument("out", type=click.Path(dir_okay=False, path_type=Path))


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="akfs-log")
def main() -> None:
    """Compress and explain RGB-D robot logs by adaptive keyframe selection."""
    plumbing.install_log_lines(plumbing.OnceEach(log_line, user_text))
    sys.unraisablehook = plumbing.quiet_signals


main.command_class = Command  # every command: typed errors as one line and an exit code


@main.command()
@click.option("--sample", type=TYPES["Path"], help="TUM folder to run on (default: the sample).")
@click.option("--out-dir", type=TYPES["Path"], default="demo-out", help="Output folder [demo-out].")
@options(sp.SelectorConfig)
@force
@quiet
def demo(sample: Path | None, out_dir: Path, force: bool, quiet: bool, **kwargs: Any) -> None:
    """Process the shipped sample sequence into OUT_DIR and say what to open next."""
    from .app.process import demo as run

    with Bar(quiet) as bar:
        config = spec(sp.SelectorConfig, kwargs)
        s = run(out_dir, sample, sp.StrategySpec(config=config), bar, force)
    table(f"akfs-log process {s.input}", s.describe())
    say(f"next: open {s.output} in Foxglove or Rerun, or `akfs-log export {s.output} DIR`")


@main.command()
@click.argument("out", type=TYPES["Path"])
@options(sp.SynthSpec)
@force
@quiet
def synth(out: Path, force: bool, quiet: bool, **kwargs: Any) -> None:
    """Render a synthetic RGB-D scene with ground truth into a TUM-layout folder OUT, or into a
    camera driver's ROS log OUT.mcap / OUT.bag (--layout)."""
    from .app.convert import synth as run

    scene = spec(sp.SynthSpec, kwargs)
    with Bar(quiet) as bar:
        d = run(out, scene, force, bar)
    say(f"wrote {out}: {d.frames} frames of '{scene.scene}' at {scene.size} in {d.seconds:.1f} s")


@main.command()
@input_arg
@out_arg
@options(sp.SourceOptions, sp.OutputOptions, skip=("keyframes_only", "annotations_only", "summary"))
@quiet
def convert(input_path: Path, out: Path, quiet: bool, **kwargs: Any) -> None:
    """Convert INPUT (TUM/Bonn folder, MCAP, ROS 1 bag, rosbag2) to an MCAP frame stream with
    Foxglove schemas (opens in Foxglove and Rerun)."""
    from .app.convert import convert as run

    output, source = spec(sp.OutputOptions, kwargs, path=out), spec(sp.SourceOptions, kwargs)
    with Bar(quiet) as bar:
        d = run(input_path, output, source, bar)
    say(f"wrote {out}: {d.frames} frames in {d.seconds:.1f} s (skipped: {d.skipped_text})")


@main.command()
@input_arg
@options(sp.SourceOptions)
@click.option("--json", "as_json", is_flag=True, help="Print JSON for scripts.")
def inspect(input_path: Path, as_json: bool, **kwargs: Any) -> None:
    """Show what akfs-log reads from INPUT: format, topics and roles, camera, poses, skips."""
    from .app.convert import inspect_log, inspect_rows, topic_rows

    info = inspect_log(input_path, spec(sp.SourceOptions, kwargs))
    if as_json:
        return click.echo(json.dumps(info, indent=2, default=str))
    table(f"akfs-log inspect {input_path}", inspect_rows(info))
    if "topics" in info:
        table("topics", topic_rows(info), ("topic", "type", "count", "rate"))


@main.command()
@input_arg
@out_arg
@options(*SELECTING, sp.OutputOptions, sp.RecordingOptions, skip=("serve_web", "host"))
@quiet
def process(input_path: Path, out: Path, quiet: bool, **kwargs: Any) -> None:
    """Select keyframes in INPUT and write OUT.mcap: everything INPUT had, plus /akfs/* channels
    with every decision (see docs/OUTPUT.md)."""
    from .app.process import process as run

    chosen, output = strategy(kwargs), spec(sp.OutputOptions, kwargs, path=out)
    source, recording = spec(sp.SourceOptions, kwargs), spec(sp.RecordingOptions, kwargs)
    with Bar(quiet) as bar:
        s = run(input_path, output, source, chosen, recording, bar)
    table(f"akfs-log process {s.input}", s.describe())


@main.command()
@click.argument("annotated", type=TYPES["Path"])
@click.argument("out_dir", type=TYPES["Path"])
@click.option("--format", "fmt", type=click.Choice(sp.EXPORT_FORMATS), default="tum", help="[tum]")
@options(sp.SourceOptions, skip=sp.EXPORT_SKIPS)
@force
@quiet
def export(annotated: Path, out_dir: Path, fmt: str, force: bool, quiet: bool, **kw: Any) -> None:
    """Write the keyframes of an annotated MCAP for training: a TUM-layout folder, a nerfstudio
    dataset (transforms.json), a COLMAP text model (sparse/0) or keyframes.csv (docs/OUTPUT.md)."""
    from .app.export import export_keyframes

    with Bar(quiet) as bar:
        n = export_keyframes(annotated, out_dir, force, bar, fmt, spec(sp.SourceOptions, kw))
    say(f"wrote {out_dir}: {n} keyframes")


@main.command()
@input_arg
@options(*SELECTING, sp.RecordingOptions)
@force
@quiet
def view(input_path: Path, force: bool, quiet: bool, **kw: Any) -> None:
    """Recompute the selection on INPUT and show it in Rerun (--spawn, --rrd, --serve-web)."""
    from .app.select import view as run

    def serve(url: str) -> None:  # --serve-web: serve until Ctrl-C (exit 130) or SIGTERM (143)
        host = spec(sp.RecordingOptions, kw).host
        reach = "this machine only" if host in ("127.0.0.1", "::1", "localhost") else host
        line("serving ", "green", f"the recording at {url} on {reach} (Ctrl-C stops)")
        plumbing.until_stopped()

    recording, source = spec(sp.RecordingOptions, kw), spec(sp.SourceOptions, kw)
    with Bar(quiet) as bar:
        done = run(input_path, recording, source, strategy(kw), bar, serve, force)
    say(f"recorded {done.frames} frames, {done.keyframes} keyframes to {done.where}")


@main.command(name="eval")
@click.argument("inputs", nargs=-1, type=TYPES["Path"])
@options(sp.EvalOptions, *SELECTING, skip=("strategy", *sp.StrategyOptions.GUARDS))
@quiet
def eval_command(inputs: tuple[Path, ...], quiet: bool, **kwargs: Any) -> None:
    """Compare strategies on INPUT logs or the suite (prediction, TSDF, coverage), each matched
    to the count --kfcr (several), --target-kfcr or --keyframes gives; without, at its defaults."""
    from .app.evaluate import SHOWN, evaluate

    what, budget = spec(sp.EvalOptions, kwargs), strategy(kwargs)
    command = "akfs-log " + " ".join(sys.argv[1:]) if sys.argv[1:] else "akfs-log eval"
    with Bar(quiet) as bar:
        done = evaluate(list(inputs), what, budget, spec(sp.SourceOptions, kwargs), command, bar)
    table(f"akfs-log eval ({done.budget})", [tuple(r[c] for c in SHOWN) for r in done.rows], SHOWN)
    say(f"wrote {what.out}/results.csv, results.json, {len(done.plots)} plots, {done.report}")
    for note in done.notes:
        log_line("note", note)


@main.command()
@click.argument("inputs", nargs=-1, required=True)
@options(sp.BatchOptions, *SELECTING, sp.OutputOptions, skip=("summary", "force"))
@quiet
def batch(inputs: tuple[str, ...], quiet: bool, **kwargs: Any) -> None:
    """Process many logs (files, folders, glob patterns), each exactly as `process` would.
    One bad log does not stop the others; the exit code is 1 if any failed."""
    from .app.batch import Tally, plan, run_batch

    how, chosen = spec(sp.BatchOptions, kwargs), strategy(kwargs)
    jobs = plan(inputs, Path(how.out_dir or "."), spec(sp.SourceOptions, kwargs), chosen, **kwargs)
    tally = Tally(Path(how.out_dir or ".") / "manifest.jsonl")

    def report(r: dict) -> None:
        bar.step()
        style = {"ok": "green", "skipped": "cyan", "failed": "red"}[r["status"]]
        line(f"{r['status']:>7} ", style, tally.add(r))
        for said in r.get("warnings") or []:
            line("warning: ", "yellow", user_text(f"{r['input']}: {said}"))

    with Bar(quiet) as bar:
        bar.begin(f"batch ({how.engine})", len(jobs))
        run_batch(jobs, how, report)
    say(tally.summary())
    for r in tally.failed:
        line("failed: ", "bold red", f"{r['input']}: {r['error']}")
    sys.exit(1 if tally.failed else 0)
