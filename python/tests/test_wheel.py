"""The wheel itself: one abi3 module, no ONNX Runtime of its own, only numpy and onnxruntime
beside it once installed."""

import zipfile


def test_the_wheel_holds_one_module_and_no_runtime_library(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert wheel.name.startswith("wint3r-0.1.0-cp310-abi3-")
    assert [n for n in names if n.endswith(".so")] == ["wint3r/_wint3r.abi3.so"]
    assert not [n for n in names if "onnxruntime" in n]
    assert {"wint3r/__init__.py", "wint3r/__init__.pyi", "wint3r/py.typed"} <= set(
        names
    )


def test_installed_it_brings_only_numpy_and_onnxruntime(py):
    got = py.json(
        """
import importlib.metadata as md, json, wint3r
names = sorted(d.metadata["Name"].lower() for d in md.distributions())
print(json.dumps([names, md.requires("wint3r"), wint3r.__file__]))
"""
    )
    names, requires, where = got
    assert "wint3r" in names and "numpy" in names and "onnxruntime" in names
    assert not {"torch", "maturin"} & set(names)
    assert sorted(requires) == ["numpy>=1.23", "onnxruntime==1.31.1"]
    assert "site-packages" in where
