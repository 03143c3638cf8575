"""YAML read safely, a key given twice refused: for the files users write or edit
(hyperparameter files, a run's ``config.yaml``, the RL Zoo's ``args.yml`` and
``config.yml``)."""

from __future__ import annotations

from typing import Any

import yaml


class UniqueKeyLoader(yaml.SafeLoader):
    r"""YAML's safe loader, refusing a key given twice in one mapping (PyYAML keeps the
    later one unsaid, which drops a whole section written twice).

    Examples
    --------
    >>> import yaml
    >>> from agents.yaml_files import UniqueKeyLoader
    >>> yaml.load("secondary:\n  n_steps: 512\n  n_steps: 256\n", UniqueKeyLoader)
    Traceback (most recent call last):
    ...
    yaml.constructor.ConstructorError: while constructing a mapping
    ...
    found the key 'n_steps' a second time (the first is on line 2)
    ...
    """

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # <<: *anchor, its keys may be overridden
                continue
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, str | int | float | bool):  # unhashable: PyYAML's error
                continue
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping",
                    node.start_mark,
                    f"found the key {key!r} a second time (the first is on line {seen[key]})",
                    key_node.start_mark,
                )
            seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)
