"""Model choice (dfdcal.fit.compare): BIC picks the generating family."""


def test_model_comparison_picks_the_generating_family(auto_fit):
    family, _, _, out = auto_fit
    assert out.record.family == family, out.report
    assert out.record.chosen_by.startswith("auto")
    bics = {r["family"]: r["delta_bic"] for r in out.record.comparison}
    assert bics[family] == 0 and all(v > 10 for k, v in bics.items() if k != family)
