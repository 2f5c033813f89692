"""Warnings as the user reads them: each distinct line once, lines that many prims share folded into one."""

from semantics_cli.model.warning_lines import shape, split_subject, summarize


def test_distinct_lines_are_kept_once_in_order():
    lines = ["b: two", "a: one", "b: two", "a: one", "c"]
    assert summarize(lines) == ["b: two", "a: one", "c"]


def test_many_prims_with_one_message_become_one_line_counting_them():
    lines = [f"/World/L{i}: light shaping (cone, focus, IES) is not supported; ignored" for i in range(7)]
    (line,) = summarize(lines)
    assert line == ("7 prims: light shaping (cone, focus, IES) is not supported; ignored "
                    "(/World/L0, /World/L1, /World/L2 and 4 more)")


def test_messages_that_differ_in_paths_and_names_fold_and_say_whose_words_they_are():
    lines = [f"/Looks/M{i}/S: inputs:diffuseColor is driven by /Looks/M{i}/Tex (UsdUVTexture) reading 'm{i}.png'"
             for i in range(4)]
    (line,) = summarize(lines)
    assert line.startswith("4 prims: inputs:diffuseColor is driven by /Looks/M0/Tex (UsdUVTexture) reading 'm0.png'")
    assert line.endswith("(shown for /Looks/M0/S; also /Looks/M1/S, /Looks/M2/S and 1 more)")


def test_two_lines_stay_as_they_are_and_other_shapes_are_not_mixed_in():
    two = ["/A: inputs:diffuse multiplier is not supported; ignored",
           "/B: inputs:diffuse multiplier is not supported; ignored"]
    other = [f"/S{i}: rect light texture is not supported; using its constant color" for i in range(3)]
    out = summarize(two + other + ["scene has no usable light: lighting it with a constant white dome of radiance 1"])
    assert out[:2] == two
    assert out[2].startswith("3 prims: rect light texture") and "(/S0, /S1, /S2)" in out[2]
    assert out[3].startswith("scene has no usable light") and len(out) == 4


def test_one_prim_at_many_time_codes_is_one_line():
    lines = [f"/World/Bad: non-finite transform at time {t}: skipped" for t in range(1, 121)]
    assert summarize(lines) == ["/World/Bad: non-finite transform at time 1: skipped (and 119 more like it)"]


def test_subjects_and_shapes():
    assert split_subject("/Mat/S.inputs:file: missing") == ("/Mat/S.inputs:file", "missing")
    assert split_subject("/World/A and 1 more: subdivision meshes") == (None, "/World/A and 1 more: subdivision meshes")
    assert split_subject("3 Points prim(s) not rendered") == (None, "3 Points prim(s) not rendered")
    assert shape("/A/B: 24 faceVarying normals of 'x.usd'") == "/…: # faceVarying normals of '…'"
