"""The scene schema (`tumbler_ode.scenes.schema`): docs/SCENES.md lists every key, generated
from it.
"""

from __future__ import annotations

import re

from scene_helpers import ROOT

from tumbler_ode import scenes


def test_docs_list_every_key():
    doc = (ROOT / "docs" / "SCENES.md").read_text()
    block = re.search(r"<!-- BEGIN KEYS.*?-->\n(.*)<!-- END KEYS -->", doc, re.S)
    assert block.group(1).strip() == scenes.schema_reference().strip()
    for table, keys in scenes.SCHEMA.items():
        for k in keys:
            assert f"`{k}`" in block.group(1), (table, k)
