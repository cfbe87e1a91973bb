"""The Hugging Face Hub: pushing finetuned policies (and resolving hub ids offline)."""
