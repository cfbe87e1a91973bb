"""draccus's help text, looked up once per config field instead of once per parser.

draccus builds an argparse parser for every config it parses: lerobot-dfx's command lines, and LeRobot's own
policy configs (`PreTrainedConfig.from_pretrained`, several per finetune: the base's, the finetuned policy's). For
each field of each parser it finds the field's help text by scanning its class's source line by line
(`draccus.wrappers.docstring.get_attribute_docstring`), which is most of what building a parser costs. That text
is a function of the class and the field name alone, so `memoize_draccus_help` caches it for the process: after
the first parse of a class, a finetune command line parses in ~0.6 of the time and a LeRobot policy config in ~0.2,
with the same help text (tests/test_cli.py; `scripts/bench_config_parse.py` measures it). draccus's modules call
the function through the module attribute, so replacing that attribute covers every caller, LeRobot's included.
"""

from __future__ import annotations

import functools


@functools.cache
def memoize_draccus_help() -> None:
    """Cache draccus's help-text lookup per (class, field) for this process (idempotent)."""
    from draccus.wrappers import docstring

    docstring.get_attribute_docstring = functools.cache(docstring.get_attribute_docstring)
