"""Checks a dive log's messages against Foxglove's published protobuf schemas.

Input (argv[1]): JSON written by tests/dive_log.rs from an MCAP file:
  {"schemas": {NAME: {"encoding": ..., "data": BASE64}}, "messages": [[NAME, BASE64], ...]}
For every foxglove.* schema, the descriptor the log declares is compared field by field with the one in the
official generated classes (PyPI `foxglove-schemas-protobuf`), and every message is decoded with the official class
and must leave no unknown field and no unknown enum value, at any depth. hippo3d.* messages are decoded with the
descriptor the log declares, to the same rule. Prints a JSON report; exits 1 on any error.
"""

import base64
import importlib
import json
import sys

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.unknown_fields import UnknownFieldSet


def official_class(name):
    """The published class of foxglove.NAME (its module registers it, with its dependencies)."""
    short = name.split(".", 1)[1]
    module = importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2")
    return getattr(module, short)


def logged_pool(data):
    """A pool holding the files of the FileDescriptorSet a schema record carries."""
    files = descriptor_pb2.FileDescriptorSet.FromString(data).file
    pool = descriptor_pool.DescriptorPool()
    added, pending = set(), list(files)
    while pending:
        ready = [f for f in pending if all(d in added for d in f.dependency)]
        if not ready:
            raise ValueError(f"unresolvable dependencies: {[f.name for f in pending]}")
        for f in ready:
            pool.Add(f)
            added.add(f.name)
            pending.remove(f)
    return pool


def field_key(f):
    type_name = f.message_type.full_name if f.message_type else (f.enum_type.full_name if f.enum_type else "")
    return (f.name, f.type, f.is_repeated, type_name)


def compare(logged, official, errors, seen):
    """The logged message type's fields are the published ones (same numbers, names, types), recursively."""
    if logged.full_name in seen:
        return
    seen.add(logged.full_name)
    if logged.full_name != official.full_name:
        errors.append(f"{logged.full_name}: published as {official.full_name}")
        return
    theirs = {f.number: f for f in official.fields}
    for f in logged.fields:
        o = theirs.get(f.number)
        if o is None:
            errors.append(f"{logged.full_name}.{f.name} = {f.number}: not in the published schema")
        elif field_key(f) != field_key(o):
            errors.append(f"{logged.full_name}.{f.name}: {field_key(f)} but published {field_key(o)}")
        elif f.message_type is not None:
            compare(f.message_type, o.message_type, errors, seen)
        elif f.enum_type is not None:
            if {v.number for v in f.enum_type.values} != {v.number for v in o.enum_type.values}:
                errors.append(f"{f.enum_type.full_name}: values differ from the published enum")
    missing = sorted(set(theirs) - {f.number for f in logged.fields})
    if missing:
        errors.append(f"{logged.full_name}: lacks published fields {[theirs[n].name for n in missing]}")


def strays(message, path):
    """Unknown fields and unknown enum values in a decoded message, at any depth."""
    found = []
    if len(UnknownFieldSet(message)):
        found.append(f"{path}: unknown fields")
    for f, value in message.ListFields():
        values = value if f.is_repeated else [value]
        for i, v in enumerate(values):
            where = f"{path}.{f.name}" + (f"[{i}]" if f.is_repeated else "")
            if f.type == FieldDescriptor.TYPE_MESSAGE:
                found.extend(strays(v, where))
            elif f.type == FieldDescriptor.TYPE_ENUM and f.enum_type.values_by_number.get(v) is None:
                found.append(f"{where}: unknown enum value {v}")
    return found


def main():
    with open(sys.argv[1], encoding="utf-8") as f:
        log = json.load(f)
    errors, checked, classes = [], {}, {}
    for name, schema in sorted(log["schemas"].items()):
        if schema["encoding"] != "protobuf":
            errors.append(f"{name}: schema encoding {schema['encoding']}, not protobuf")
            continue
        pool = logged_pool(base64.b64decode(schema["data"]))
        logged = pool.FindMessageTypeByName(name)
        if name.startswith("foxglove."):
            try:
                cls = official_class(name)
            except (ImportError, AttributeError):
                errors.append(f"{name}: Foxglove publishes no such schema")
                continue
            compare(logged, cls.DESCRIPTOR, errors, set())
            classes[name] = cls
        else:
            classes[name] = message_factory.GetMessageClass(logged)
    for name, data in log["messages"]:
        cls = classes.get(name)
        if cls is None:
            continue
        message = cls()
        try:
            message.ParseFromString(base64.b64decode(data))
        except Exception as e:  # noqa: BLE001 (any decoding failure is the finding)
            errors.append(f"{name}: does not decode: {e}")
            continue
        found = strays(message, name)
        errors.extend(found[:5])
        checked[name] = checked.get(name, 0) + 1
    print(json.dumps({"checked": checked, "errors": errors[:200], "error_count": len(errors)}))
    sys.exit(1 if errors else 0)


if __name__ == "__main__":
    main()
