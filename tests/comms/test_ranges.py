"""The one parser of integer ranges (agent ids, seeds) and its inverse."""

import pytest

from comms.ranges import format_ranges, parse_ranges


def test_ranges_parse_sorted_and_once():
    assert parse_ranges("0-3") == (0, 1, 2, 3)
    assert parse_ranges("5") == (5,)
    assert parse_ranges("7, 0,2,5-6,2") == (0, 2, 5, 6, 7)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (",", "is not a number"),
        ("", "is not a number"),
        ("-1", "is not a number"),
        ("a-3", "is not a number"),
        ("3-1", "runs backwards"),
        ("1.5", "is not a number"),
    ],
)
def test_bad_ranges_are_refused_naming_the_flag_and_the_item(text, match):
    with pytest.raises(ValueError, match=match) as err:
        parse_ranges(text, "--seeds")
    assert str(err.value).startswith("--seeds: ")


def test_formatting_is_the_inverse():
    assert format_ranges((8, 9, 10, 12)) == "8-10,12"
    assert format_ranges([3]) == "3" and format_ranges([]) == ""
    for text in ("0-3", "0,2,5-7", "1,3,5"):
        assert format_ranges(parse_ranges(text)) == text
