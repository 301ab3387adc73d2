"""The one change detector: resume signatures and recorded fingerprints keep their bytes."""

import hashlib
import os

from annotate.fingerprint import content_fingerprint, stat_signature


def test_stat_signature_is_the_documented_formula(tmp_path):
    a = tmp_path / "a.bin"
    a.write_bytes(b"x" * 10)
    os.utime(a, ns=(1, 1_000_000_007))
    expected = hashlib.sha1(b"seed" + b"a.bin:10:1000000007;" + b"gone:-;").hexdigest()[:16]
    assert stat_signature([("a.bin", a), ("gone", tmp_path / "gone"), ("skipped", None)], seed=b"seed") == expected
    a.write_bytes(b"y" * 11)  # a changed file changes the signature
    assert stat_signature([("a.bin", a)]) != expected


def test_content_fingerprint_streams_and_labels(tmp_path):
    big = tmp_path / "big"
    big.write_bytes(os.urandom((1 << 20) + 17))  # over one read chunk
    small = tmp_path / "small"
    small.write_bytes(b"abc")
    items = [("big", big), ("missing", tmp_path / "missing"), ("small", small)]
    plain = hashlib.blake2b(big.read_bytes() + b"abc", digest_size=16).hexdigest()
    labelled = hashlib.blake2b(b"big" + big.read_bytes() + b"small" + b"abc", digest_size=16).hexdigest()
    assert content_fingerprint(items, labelled=False) == plain
    assert content_fingerprint(items, labelled=True) == labelled
