from pathlib import Path

import pytest
from pydantic import ValidationError

from shared.config import ServiceSettings


def test_environment_sets_the_common_fields(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("ARAMIS_DATA_DIR", str(tmp_path / "d"))
    monkeypatch.setenv("ARAMIS_NATS_URL", "nats://example:4222")
    s = ServiceSettings()
    assert s.data_dir == (tmp_path / "d").resolve()
    assert s.nats_url == "nats://example:4222"
    assert s.sqlite_path.parent == s.data_dir
    assert s.nats_store_dir.parent == s.data_dir
    assert s.log_dir.parent == s.data_dir


def test_sqlite_is_the_default_store(tmp_path: Path) -> None:
    s = ServiceSettings(data_dir=tmp_path)
    assert s.resolved_database_url == f"sqlite+aiosqlite:///{tmp_path.resolve() / 'aramis.sqlite3'}"
    s2 = ServiceSettings(data_dir=tmp_path, database_url="postgresql+asyncpg://u@h/db")
    assert s2.resolved_database_url == "postgresql+asyncpg://u@h/db"


def test_ensure_dirs_creates_the_layout(tmp_path: Path) -> None:
    s = ServiceSettings(data_dir=tmp_path / "new")
    s.ensure_dirs()
    s.ensure_dirs()
    assert s.nats_store_dir.is_dir() and s.log_dir.is_dir()


def test_bad_log_level_names_the_field(tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="log_level"):
        ServiceSettings(data_dir=tmp_path, log_level="LOUD")
