import pytest

from locbench import Localizer
from locbench.errors import ConfigError, LocbenchError
from locbench.localizer import list_localizers, load_localizer_class


def test_builtin_localizers_are_entry_points():
    names = dict(list_localizers())
    assert "mean-pose" in names and "retrieval" in names
    cls = load_localizer_class("mean-pose")
    assert issubclass(cls, Localizer) and cls.name == "mean-pose"


def test_dotted_path_and_errors():
    cls = load_localizer_class("plugins:FirstPoseLocalizer")
    assert cls.name == "plugins:FirstPoseLocalizer"
    with pytest.raises(LocbenchError, match="unknown localizer 'nope'"):
        load_localizer_class("nope")
    with pytest.raises(LocbenchError, match="cannot import"):
        load_localizer_class("plugins:Missing")
    with pytest.raises(LocbenchError, match="not a subclass"):
        load_localizer_class("plugins:record")


def test_configuration_is_merged_frozen_and_checked():
    cls = load_localizer_class("plugins:FirstPoseLocalizer")
    localizer = cls({"fail_every": 2})
    assert localizer.conf["fail_every"] == 2 and localizer.conf["job_fails"] is False
    with pytest.raises(TypeError):
        localizer.conf["fail_every"] = 3
    with pytest.raises(ConfigError, match=r"unknown option plugins:FirstPoseLocalizer.fail_evry"):
        cls({"fail_evry": 2})
    assert cls.supports_caching()
    assert not load_localizer_class("plugins:WrongCountLocalizer").supports_caching()
