"""Post-processing of recorded experiments: fix a JSON file in many run folders at once.

The 2022 ``change_experiment_jsons`` swallowed every error; this one lets them propagate, so a
correction is either applied where it should be or reported.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any


def change_experiment_jsons(
    update: Mapping[str, Any],
    experiment_directory: str | Path,
    json_file_name: str,
    rule: Callable[[Path], bool],
    replace: bool = False,
) -> list[Path]:
    """Update (or, with ``replace``, overwrite) ``json_file_name`` in every matching folder.

    Walks ``experiment_directory``; in each folder for which ``rule(folder)`` is true and that
    holds ``json_file_name``, the file's top-level keys are updated from ``update`` (or its
    whole content replaced). Returns the files changed. A file that is not a JSON object (when
    updating) or cannot be read raises; nothing is swallowed. Each file is rewritten atomically.
    """
    changed: list[Path] = []
    for folder, _dirs, files in sorted(os.walk(experiment_directory)):
        path = Path(folder)
        if json_file_name not in files or not rule(path):
            continue
        target = path / json_file_name
        if replace:
            content: Any = dict(update)
        else:
            content = json.loads(target.read_text("utf-8"))
            if not isinstance(content, dict):
                raise ValueError(f"{target} is not a JSON object, it cannot be updated")
            content.update(update)
        tmp = target.with_name(target.name + ".tmp")
        tmp.write_text(json.dumps(content, indent=1), "utf-8")
        tmp.replace(target)
        changed.append(target)
    return changed
