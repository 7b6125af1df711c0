"""``vcmrig config save|load|list|show|diff``: named configurations from the command line.

Like the other operator commands these talk to the stack directly: the live configuration is read
back and applied over the Zenoh request queryables (:mod:`vcmrig.configuration.live`), the named
versions are the same SQLite file the API uses (``<recorder.data_dir>/<api.configurations_db>``,
``--store`` to choose another). References: ``NAME`` (latest), ``NAME@VERSION``, ``current``
(the running stack), ``hash:HEX`` (a saved version or a recorded move's configuration).

Exit codes: 0 ok, 1 the stack refused or did not answer, 2 bad input (name, reference, contents,
unknown name or version).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vcmrig.configuration.contents import ConfigError, diff, with_changes
from vcmrig.configuration.store import ConfigStore, Ref, Resolved, Version, resolve, store_path


class _Session:
    """The Zenoh client and the recorder's database, opened only when a command needs them."""

    def __init__(self, args: argparse.Namespace) -> None:
        from vcmrig.runtime.cli import settings_of

        self.args = args
        self.settings = settings_of(args)
        self._client: Any = None

    def store(self, *, create: bool = True) -> ConfigStore:
        path = Path(self.args.store) if self.args.store else store_path(self.settings)
        return ConfigStore(path, create=create)

    def client(self) -> Any:
        if self._client is None:
            from vcmrig.runtime.ops import RigClient

            a = self.args
            self._client = RigClient.connect(
                self.settings, zenoh_mode=a.mode, connect=a.connect, timeout=a.timeout
            )
        return self._client

    def live(self) -> dict[str, Any]:
        from vcmrig.configuration.live import capture

        return capture(self.client())

    def recorded(self, prefix: str) -> list[tuple[str, dict[str, Any]]]:
        from vcmrig.recorder.store import StoreReader, default_db_path

        s = self.settings
        with StoreReader(default_db_path(s.data_dir(), s.recorder.db_file)) as reader:
            return reader.find_configs(prefix)

    def resolve(self, st: ConfigStore, text: str) -> Resolved:
        return resolve(st, Ref.parse(text), live=self.live, recorded=self.recorded)

    def close(self) -> None:
        if self._client is not None:
            self._client.close()


def _value(text: str) -> Any:
    """A ``--set`` value: JSON (3000, true, null, "rls"), else the text itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _changes(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        path, sep, value = item.partition("=")
        if not sep or not path:
            raise ConfigError(f"--set {item!r}: use FIELD=VALUE, e.g. gains.kp=3000")
        out[path.strip()] = _value(value.strip())
    return out


def _summary(v: Version) -> str:
    note = f" — {v.note}" if v.note else ""
    return f"{v.label}  {v.hash[:12]}  ({v.origin}){note}"


def _fmt(x: Any) -> str:
    return "–" if x is None else json.dumps(x)


def _print_changes(changes: list[dict[str, Any]], a: str = "a", b: str = "b") -> None:
    if not changes:
        print("  no differences")
        return
    width = max(len(c["path"]) for c in changes)
    for c in changes:
        print(f"  {c['path']:<{width}}  {_fmt(c['a'])} ({a})  ->  {_fmt(c['b'])} ({b})")


def _cmd_list(s: _Session) -> int:
    with s.store(create=False) as st:
        items = st.names()
    if s.args.json:
        print(json.dumps(items))
    elif not items:
        print("no saved configurations (vcmrig config save NAME saves the live one)")
    for i in [] if s.args.json else items:
        print(f"{i['name']}@{i['version']}  {i['hash'][:12]}  ({i['versions']} version(s))")
    return 0


def _cmd_show(s: _Session) -> int:
    with s.store(create=False) as st:
        r = s.resolve(st, s.args.ref)
    out = {"ref": r.ref, "hash": r.hash, "labels": r.labels, "contents": r.contents}
    if r.version is not None:
        out.update(r.version.summary())
    print(json.dumps(out, indent=None if s.args.json else 2))
    return 0


def _cmd_save(s: _Session) -> int:
    a = s.args
    with s.store() as st:
        if a.file:
            if a.base or a.set:
                raise ConfigError("give --file, or --from/--set, not both")
            doc = json.loads(Path(a.file).read_text())
            doc = doc.get("contents", doc) if isinstance(doc, dict) else doc
            origin = f"file:{Path(a.file).name}"
        else:
            ref = Ref.parse(a.base or "current")
            r = resolve(st, ref, live=s.live, recorded=s.recorded)
            doc = r.contents
            origin = f"live:{s.settings.rig.id}" if ref.kind == "current" else str(ref)
            if a.set:
                changes = _changes(a.set)
                doc = with_changes(doc, changes)
                origin += " + " + ", ".join(sorted(changes))
        v = st.save(a.name, doc, note=a.note, origin=origin, period=s.settings.rig.T)
    if a.json:
        print(json.dumps({**v.summary(), "contents": v.contents}))
    else:
        print(f"saved {_summary(v)}")
    return 0


def _cmd_load(s: _Session) -> int:
    from vcmrig.configuration.live import load

    ref = Ref.parse(s.args.ref)
    if ref.kind != "saved":
        raise ConfigError(f"load takes a saved NAME[@VERSION], not {s.args.ref!r}")
    with s.store(create=False) as st:
        v = st.get(ref.name, ref.version)
    result = load(s.client(), v.contents)
    out = {"name": v.name, "version": v.version, "hash": v.hash, **result.as_dict()}
    if s.args.json:
        print(json.dumps(out))
    else:
        print(f"loaded {v.label} ({v.hash[:12]}):")
        _print_changes(result.changes, "before", "now")
        state = "matches" if result.matches else "DIFFERS"
        print(f"read back {result.readback_hash[:12]}: {state}")
        if result.mismatches:
            _print_changes(result.mismatches, "version", "read back")
        if result.not_in_configuration:
            print(f"left as they are: {', '.join(result.not_in_configuration)}")
    return 0 if result.matches else 1


def _cmd_diff(s: _Session) -> int:
    with s.store(create=False) as st:
        ra, rb = s.resolve(st, s.args.a), s.resolve(st, s.args.b)
    changes = diff(ra.contents, rb.contents)
    if s.args.json:
        out = {
            "a": {"ref": ra.ref, "hash": ra.hash, "labels": ra.labels},
            "b": {"ref": rb.ref, "hash": rb.hash, "labels": rb.labels},
            "equal": not changes,
            "changes": changes,
        }
        print(json.dumps(out))
    else:
        print(f"a = {ra.ref} ({ra.hash[:12]}), b = {rb.ref} ({rb.hash[:12]})")
        _print_changes(changes)
    return 0


def _run(fn: Callable[[_Session], int]) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        s = _Session(args)
        try:
            return fn(s)
        except ConfigError as exc:
            print(f"vcmrig config {args.config_command}: {exc}", file=sys.stderr)
            return 2 if exc.status in (404, 422) else 1
        except (OSError, json.JSONDecodeError) as exc:
            print(f"vcmrig config {args.config_command}: {exc}", file=sys.stderr)
            return 2
        finally:
            s.close()

    return run


def add_config_commands(sub: Any) -> None:
    """Register ``vcmrig config ...`` on the ``vcmrig`` sub-parsers."""
    from vcmrig.runtime.cli import _op_common

    p = sub.add_parser("config", help="named configurations: save, load, list, show, diff")
    cs = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)

    def action(name: str, text: str, fn: Callable[[_Session], int]) -> argparse.ArgumentParser:
        q = cs.add_parser(name, help=text)
        _op_common(q)
        q.add_argument("--store", help="configurations SQLite file (api.configurations_db)")
        q.set_defaults(func=_run(fn))
        return q

    action("list", "saved names with their latest version", _cmd_list)
    q = action("show", "one configuration's contents (NAME[@V], current, hash:HEX)", _cmd_show)
    q.add_argument("ref")
    q = action("save", "save the next version of NAME (live or changed)", _cmd_save)
    q.add_argument("name")
    q.add_argument("--note", default="", help="free text kept with the version")
    q.add_argument("--from", dest="base", help="start from this reference instead of current")
    q.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE",
        help="change a field, e.g. gains.kp=3000 or estimators.rls.lam=0.995 (repeatable)",
    )  # fmt: skip
    q.add_argument("--file", help="complete contents from a JSON file (as `show --json` prints)")
    q = action("load", "apply a saved version to the live controller and estimator", _cmd_load)
    q.add_argument("ref", help="NAME or NAME@VERSION")
    q = action("diff", "field-by-field differences of two configurations", _cmd_diff)
    q.add_argument("a")
    q.add_argument("b")
