"""Specification families: the paper's templates (:mod:`specs.templates`), their type keys
(:mod:`specs.type_keys`), the paper's published tables (:mod:`specs.paper_tables`) and drawing
specifications seeded by key (:mod:`specs.sampler`); one specification as one value (:class:`Spec`)."""

from specs.spec import Spec, spec_list, starts_of

__all__ = ["Spec", "spec_list", "starts_of"]
