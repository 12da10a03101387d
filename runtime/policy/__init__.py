"""The 3D-VLM policy: tokens, the reference prompt, KV-cache generation over onnxruntime, constrained decoding of
the action grammar, and the action parser (dynam3d-reference.md §7). No torch here: ORT and tokenizers only.

Modules: `actions` (Action, parse_action, step limit), `grammar` (ActionGrammar, TokenTrie), `prompt` (ChatFormat,
PromptBuilder, splice, ActionHistory, caps), `tokens` (TokenEncoder over the heads), `decoder` (open_decoder:
ValuesDecoder on the CPU, OrtDecoder on CUDA), `generate` (greedy, constrained), `watchdog` (StallWatchdog), `policy`
(Policy, PolicyConfig, PolicyInput, StepStats).
"""
