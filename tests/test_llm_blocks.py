"""LLM building blocks on a tiny Qwen 3.5: tokenizer round trip and determinism, answer-only loss
mask, hidden-state shapes and padding invariance, a few AdamW steps lowering the loss, one hybrid
(linear-attention) forward, checkpoint save/load (text and vision-language layouts)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from clear_data.errors import ConfigError
from clear_models.llm.hidden import extract_hidden
from clear_models.llm.model import build_model, load_base, model_hash, save_model
from clear_models.llm.sequences import IGNORE_INDEX, answer_tokens, collate, encode_example
from clear_models.llm.tokenizer import IM_END, chat_completion, chat_prefix, load_tokenizer, train_tokenizer

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def qa_rows(qa_dataset):
    return qa_dataset.read("qa").to_pylist()


def _texts(rows):
    return [chat_prefix(r["prompt"], r["question"]) + chat_completion(r["answer"]) for r in rows]


@pytest.fixture(scope="module")
def tokenizer(qa_rows):
    return train_tokenizer(_texts(qa_rows), vocab_size=1024)


def test_tokenizer_round_trip_and_determinism(qa_rows, tokenizer, tmp_path):
    again = train_tokenizer(_texts(qa_rows), vocab_size=1024)
    assert again.backend_tokenizer.to_str() == tokenizer.backend_tokenizer.to_str()
    samples = _texts(qa_rows[::97]) + ["Ünïcödé 東京 🚗 naïve", "  two  spaces\tTAB\n\nnl ", "", "-0.05, 123456.7"]
    for s in samples:
        assert tokenizer.decode(tokenizer(s, add_special_tokens=False)["input_ids"]) == s
    ids = tokenizer("speed 11.5", add_special_tokens=False)["input_ids"]
    assert [t for t in tokenizer.convert_ids_to_tokens(ids) if t.isdigit()] == ["1", "1", "5"]  # one digit a token
    assert len(tokenizer(IM_END, add_special_tokens=False)["input_ids"]) == 1
    tokenizer.save_pretrained(str(tmp_path / "tok"))
    loaded = load_tokenizer(tmp_path / "tok")
    assert all(loaded(s)["input_ids"] == tokenizer(s)["input_ids"] for s in samples)
    assert (loaded.pad_token_id, loaded.eos_token_id) == (tokenizer.pad_token_id, tokenizer.eos_token_id) == (0, 2)


def test_answer_only_loss_mask(qa_rows, tokenizer):
    row = next(r for r in qa_rows if r["qa_type"] == "lead_vehicle")
    ex = encode_example(tokenizer, row["prompt"], row["question"], row["answer"])
    prefix = tokenizer(chat_prefix(row["prompt"], row["question"]), add_special_tokens=False)["input_ids"]
    assert list(ex.input_ids[:len(prefix)]) == prefix and not ex.truncated
    assert all(v == IGNORE_INDEX for v in ex.labels[:len(prefix)])
    answer = [v for v in ex.labels if v != IGNORE_INDEX]
    assert tokenizer.decode(answer) == row["answer"] + IM_END and answer == list(ex.input_ids[len(prefix):])
    short = encode_example(tokenizer, row["prompt"], row["question"], row["answer"], max_length=len(answer) + 5)
    assert short.truncated and len(short) == len(answer) + 5 and [v for v in short.labels if v != IGNORE_INDEX] == answer
    roomy = encode_example(tokenizer, row["prompt"], row["question"], row["answer"], max_length=len(ex) + 1)
    assert roomy == ex  # a prompt that fits is kept whole …
    cut = encode_example(tokenizer, row["prompt"], row["question"], row["answer"], max_length=len(ex) - 3)
    assert cut.truncated and cut.input_ids == ex.input_ids[3:]  # … one that does not loses just its first tokens
    other = encode_example(tokenizer, qa_rows[0]["prompt"], "Q?", "No.")
    batch = collate([ex, other], tokenizer.pad_token_id)
    assert batch["input_ids"].shape == batch["labels"].shape == batch["attention_mask"].shape == (2, len(ex))
    assert (batch["labels"][batch["attention_mask"] == 0] == IGNORE_INDEX).all()
    model = build_model("tiny", tokenizer, seed=0)
    with torch.no_grad():
        out = model(**batch)
    logits, labels = out.logits[:, :-1], batch["labels"][:, 1:]
    manual = torch.nn.functional.cross_entropy(logits.reshape(-1, logits.shape[-1]), labels.reshape(-1), ignore_index=-100)
    assert torch.allclose(out.loss, manual, atol=1e-5)
    assert answer_tokens(batch) == len(answer) + len([v for v in other.labels if v != IGNORE_INDEX])


def test_hidden_state_shapes_and_padding(qa_rows, tokenizer):
    model = build_model("tiny", tokenizer, seed=1)
    texts = [chat_prefix(r["prompt"]) for r in qa_rows[:3 * 8:8]] + ["<|im_start|>user\nhi"]
    h = extract_hidden(model, tokenizer, texts, layers=(-1, 0, 2), last_k=6, batch_size=4)
    assert h.states.shape == (4, 3, 6, 128) and h.states.dtype == np.float16
    assert h.mask[:3].all() and h.lengths[3] < 6 and h.mask[3].sum() == h.lengths[3] and h.mask[3, -1]
    ids = torch.tensor([tokenizer(texts[0], add_special_tokens=False)["input_ids"]])
    with torch.no_grad():
        last = model.model(input_ids=ids).last_hidden_state[0, -6:].numpy()  # (6, D)
        embed = model.model.embed_tokens(ids)[0, -6:].numpy()
    assert np.allclose(h.states[0, 0], last, atol=2e-3) and np.allclose(h.states[0, 1], embed, atol=1e-3)
    alone = extract_hidden(model, tokenizer, texts[1:2], layers=(-1, 0, 2), last_k=6, batch_size=1)
    assert np.allclose(alone.states[0], h.states[1], atol=2e-3)  # right padding leaves real tokens alone
    again = extract_hidden(model, tokenizer, texts, layers=(-1, 0, 2), last_k=6, batch_size=4)
    assert again.states.tobytes() == h.states.tobytes()
    full = extract_hidden(model, tokenizer, texts, layers=(-1,), last_k=None, batch_size=4)
    assert full.states.shape == (4, 1, h.lengths.max(), 128) and (full.mask.sum(1) == h.lengths).all()
    assert np.allclose(full.states[0, 0, h.lengths[0] - 6:h.lengths[0]], h.states[0, 0], atol=0)


def test_tiny_qwen_fine_tuning_lowers_the_loss(qa_rows, tokenizer):
    rows = [r for r in qa_rows if r["qa_type"] in ("stop_go", "signal", "lead_vehicle")][:8]
    examples = [encode_example(tokenizer, r["prompt"], r["question"], r["answer"], max_length=256) for r in rows]
    model = build_model("tiny", tokenizer, seed=0)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3, weight_decay=0.0)
    batches = [collate(examples[i:i + 4], tokenizer.pad_token_id) for i in (0, 4)]
    losses = []
    for step in range(12):
        loss = model(**batches[step % 2]).loss
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-2:]) < np.mean(losses[:2]) - 1.0, losses


def test_hybrid_layout_forward(tokenizer):
    model = build_model("tiny-hybrid", tokenizer, seed=0)
    assert model.config.layer_types == ["linear_attention"] * 3 + ["full_attention"]
    texts = ["<|im_start|>user\nStop or go?<|im_end|>\n", "<|im_start|>user\nIs your signal red or green? Tell me.<|im_end|>\n"]
    h = extract_hidden(model, tokenizer, texts, layers=(-1,), last_k=4, batch_size=2)
    alone = extract_hidden(model, tokenizer, texts[:1], layers=(-1,), last_k=4, batch_size=1)
    assert h.states.shape == (2, 1, 4, 128) and np.isfinite(h.states).all()
    assert np.allclose(alone.states[0], h.states[0], atol=2e-3)  # linear attention ignores right padding too


def test_checkpoint_round_trip_text_and_vl(tokenizer, tmp_path):
    from transformers import Qwen3_5Config, Qwen3_5ForConditionalGeneration, Qwen3_5VisionConfig

    model = build_model("tiny", tokenizer, seed=2)
    ids = torch.tensor([tokenizer("Go.", add_special_tokens=False)["input_ids"]])
    save_model(model, tokenizer, tmp_path / "text")
    loaded, tok = load_base(tmp_path / "text")
    assert model_hash(loaded) == model_hash(model) and tok("Go.")["input_ids"] == ids[0].tolist()
    with torch.no_grad():
        assert torch.equal(loaded(input_ids=ids).logits, model(input_ids=ids).logits)
    vision = Qwen3_5VisionConfig(depth=1, hidden_size=32, intermediate_size=64, num_heads=2, out_hidden_size=128,
                                 num_position_embeddings=16)
    vl = Qwen3_5ForConditionalGeneration(Qwen3_5Config(text_config=model.config.to_dict(), vision_config=vision.to_dict(),
                                                       tie_word_embeddings=True)).eval()
    vl.save_pretrained(str(tmp_path / "vl"))
    tokenizer.save_pretrained(str(tmp_path / "vl"))
    text_tower, _ = load_base(tmp_path / "vl")
    with torch.no_grad():
        expected = vl(input_ids=ids).logits
        assert torch.allclose(text_tower(input_ids=ids).logits, expected, atol=1e-5)
    with pytest.raises(ConfigError, match="config.json"):
        load_base(tmp_path / "missing")
