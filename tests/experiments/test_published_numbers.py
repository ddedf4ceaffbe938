"""The comparison study's numbers in README.md and docs/results.md are what its committed JSON files
give: the blocks are rebuilt from the per-rollout records and must match the pages word for word."""

from experiments import comparison


def _block(text: str, name: str) -> str:
    start, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    return text.split(start)[1].split(end)[0].strip()


def test_pages_hold_what_the_committed_results_give():
    cfg = comparison.ComparisonConfig()
    folder = comparison.ROOT / cfg.results / cfg.study()
    for path, block, content in comparison.doc_blocks(folder, len(cfg.seeds)):
        assert _block(path.read_text(), block) == content.strip(), (
            f"{path.name}'s {block} block is stale: run `python -m experiments.comparison report --write`")
