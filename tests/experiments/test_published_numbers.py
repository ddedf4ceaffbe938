"""The studies' numbers in README.md and docs/results.md are what their committed JSON files
give: the blocks are rebuilt from the per-rollout records and must match the pages word for word."""

from experiments import comparison


def _block(text: str, name: str) -> str:
    start, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    return text.split(start)[1].split(end)[0].strip()


def test_pages_hold_what_the_committed_results_give():
    cfg = comparison.ComparisonConfig()
    studies = sorted(p for p in (comparison.ROOT / cfg.results).iterdir() if p.is_dir())
    assert comparison.ROOT / cfg.results / cfg.study() in studies
    for folder in studies:  # the published study and every other one (Insertion's Table III rows)
        for path, block, content in comparison.doc_blocks(folder, comparison.planned_seeds(folder)):
            assert f"<!-- {block} -->" in path.read_text(), (
                f"{path.name} has no {block} block: run `python -m experiments.comparison report --results {folder} "
                "--write`")
            assert _block(path.read_text(), block) == content.strip(), (
                f"{path.name}'s {block} block is stale: run `python -m experiments.comparison report "
                f"--results {folder} --write`")


def test_the_insertion_lever_table_is_what_its_results_give():
    from experiments import insertion

    cfg = insertion.InsertionConfig()
    folder = insertion.ROOT / cfg.results / cfg.study()
    page = (insertion.ROOT / "docs" / "results.md").read_text()
    assert _block(page, "insertion-levers") == insertion.report(insertion.load_results(folder)).strip(), (
        "docs/results.md's insertion-levers block is stale: run `python -m experiments.insertion report --write`")


def test_the_zoo_page_holds_the_localisation_table_its_results_give():
    from experiments import localisation

    page = (localisation.ROOT / "docs" / "zoo.md").read_text()
    folder = localisation.ROOT / localisation.LocalisationConfig().results
    assert _block(page, "localisation-report") == localisation.report(folder).strip(), (
        "docs/zoo.md's localisation-report block is stale: run `python -m experiments.localisation report --write`")
